"""``python -m frtc_train.demo [--quick] [--output DIR]``: the whole FutureRTC path, end to end.

record simulated teleop episodes -> convert -> train the demo policy -> cache latents ->
train the adapter -> validate in MuJoCo -> print the table and where the plots are.
Finished stages are reused when the demo runs again (see ``frtc_train.demo.reuse``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from frtc_data.cli.runner import _stdout_closed as stdout_closed
from frtc_data.cli.runner import came_from_interrupt, expand_home, interrupted
from frtc_data.errors import FrtcUserError
from frtc_data.locks import FolderLock, LockHeldError

if TYPE_CHECKING:
    from frtc_train.demo.stage import Stage

PROG = "python -m frtc_train.demo"
DEFAULT_OUTPUT = {"full": Path("outputs/demo"), "quick": Path("outputs/demo-quick")}
LOCK_FILE = ".frtc-demo.lock"  # in ROOT/stages/, held while a demo run uses ROOT
STAGE_NAMES = (
    "record", "convert", "policy", "misalignment", "cache", "adapter", "ablation", "validate",
    "gap",
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The demo's options."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"example:\n  {PROG} --quick --output outputs/demo-quick",
    )
    parser.add_argument(
        "--quick", action="store_true", help="toy size: the same path in a few minutes"
    )
    parser.add_argument(
        "--output",
        type=Path,
        default=None,
        help="demo folder (default outputs/demo, or outputs/demo-quick with --quick)",
    )
    parser.add_argument(
        "--rerun",
        nargs="+",
        default=[],
        choices=STAGE_NAMES,
        metavar="STAGE",
        help=f"run these stages again even if finished ({', '.join(STAGE_NAMES)})",
    )
    parser.add_argument(
        "--scene", default=None,
        help="push-slide (default: FutureRTC's regime, relative actions and a puck that slides "
        "on, recorded by the steady operator), push-relative (the same, the puck stops) or "
        "push (absolute targets, the quasi-static control case)",
    )  # fmt: skip
    parser.add_argument(
        "--env", default=None, metavar="SUITE:TASK",
        help="run the demo in an env by name instead of the built-in scene: metaworld:TASK "
        "(its scripted expert records the dataset; docs/metaworld.md)",
    )  # fmt: skip
    parser.add_argument(
        "--policy-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override of recipes/demo_policy.yaml for the demo policy, after the size's and "
        "the scene's (repeatable; e.g. train.steps=10000); the stages it changes run again",
    )
    parser.add_argument(
        "--adapter-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override of recipes/demo_adapter.yaml for both adapters (repeatable)",
    )
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:N] (auto)")
    parser.add_argument("--quiet", action="store_true", help="no per-stage progress bars")
    parser.add_argument("--plan", action="store_true", help="show what would run, run nothing")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    return parser


def run(args: argparse.Namespace) -> int:
    """Build the stages for the chosen size, run them, print the summary."""
    from frtc_train.demo.runner import run_stages
    from frtc_train.demo.scenes import DEFAULT_DEMO_SCENE, get_demo_scene
    from frtc_train.demo.sizes import get_size
    from frtc_train.demo.stages import build_stages
    from frtc_train.demo.summary import format_summary, write_summary

    if args.env:
        return _run_env(args)
    size = get_size("quick" if args.quick else "full")
    scene = args.scene or DEFAULT_DEMO_SCENE
    get_demo_scene(scene)
    default = DEFAULT_OUTPUT[size.name]
    if scene != DEFAULT_DEMO_SCENE:
        default = default.with_name(f"{default.name}-{scene}")
    root: Path = (args.output or default).absolute()
    stages = build_stages(
        size, root, device=args.device, quiet=args.quiet, scene=scene,
        policy_set=args.policy_set, adapter_set=args.adapter_set,
    )  # fmt: skip
    if args.plan:
        return _plan(stages, root, f"{size.name} {scene}", args.rerun)
    with _claim(root, f"{size.name} {scene}"), _interruptible():
        print(f"frtc demo ({size.name} size, scene {scene}) in {root}", flush=True)
        results = run_stages(stages, root, rerun=args.rerun)
        print(format_summary(root, write_summary(root, size.name, results)))
    return 0


def _run_env(args: argparse.Namespace) -> int:
    """The demo in ``--env`` (frtc_train.demo.metaworld)."""
    from dataclasses import asdict

    from frtc_data.envs import parse_env_name
    from frtc_train.demo.metaworld import SIZES, build_metaworld_stages, format_metaworld_summary
    from frtc_train.demo.runner import run_stages
    from frtc_train.demo.summary import write_summary

    spec = parse_env_name(args.env)
    if spec.suite != "metaworld" or args.scene:
        raise FrtcUserError("the demo runs in --env metaworld:TASK (and takes no --scene there)")
    size = SIZES["quick" if args.quick else "full"]
    default = DEFAULT_OUTPUT[size.name].with_name(f"{DEFAULT_OUTPUT[size.name].name}-{spec.task}")
    root: Path = (args.output or default).absolute()
    stages = build_metaworld_stages(
        size, root, spec.name, device=args.device, quiet=args.quiet,
        policy_set=args.policy_set, adapter_set=args.adapter_set,
    )  # fmt: skip
    if args.plan:
        return _plan(stages, root, f"{size.name} {spec.name}", args.rerun)
    with _claim(root, f"{size.name} {spec.name}"), _interruptible():
        print(f"frtc demo ({size.name} size, {spec.name}) in {root}", flush=True)
        results = run_stages(stages, root, rerun=args.rerun)
        write_summary(root, f"{size.name} {spec.name}", results)  # ROOT/demo.json
        print(format_metaworld_summary(root, [asdict(r) for r in results]))
    return 0


def _plan(stages: Sequence[Stage], root: Path, size: str, rerun: Sequence[str]) -> int:
    """``--plan``: what each stage would do, or the one line a run would be refused with."""
    from frtc_train.demo.reuse import plan
    from frtc_train.demo.runner import check_rerun

    _refuse_other(root, size)
    check_rerun(stages, rerun)
    for number, d in enumerate(plan(stages, root, rerun), start=1):
        print(f"[{number}/{len(stages)}] {d.stage}: {d.action} ({d.reason})", flush=True)
    return 0


def _refuse_other(root: Path, size: str) -> Path:
    """Refuse a folder the demo must not run in (what :func:`_claim` would say, creating
    nothing): a file; a folder of other things (a fresh run deletes the stages' folders, such
    as ``dataset/``, before writing them); one holding another demo (another size, scene or env:
    running there would replace its finished stages); one it cannot write into; one another
    demo run is using. The marker file that says which demo a folder holds."""
    from frtc_train.demo.reuse import MARKER_DIR

    tag = root / MARKER_DIR / "size"
    existing = next((p for p in (root, *root.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise FrtcUserError(f"--output {root}: {existing} is a file; pass a folder")
    markers = [tag, *(root / MARKER_DIR / f"{name}.json" for name in STAGE_NAMES)]
    if root.is_dir() and any(root.iterdir()) and not any(m.is_file() for m in markers):
        # no demo's stages/ (another tool's stages/ folder is not one either)
        raise FrtcUserError(
            f"--output {root} holds other things and no demo (no {MARKER_DIR}/size or stage "
            f"marker); a demo run deletes and rewrites folders such as dataset/ there: pass a "
            "new or empty folder"
        )
    held = tag.read_text().strip() if tag.is_file() else ""  # empty: cut off by a full disk
    if held and held != size:
        raise FrtcUserError(
            f"{root} holds the {held!r} demo; running the {size!r} one there would replace it: "
            "pass another --output (or delete the folder)"
        )
    written = [f for f in (root / MARKER_DIR, root) if f.is_dir()] or [existing or Path("/")]
    for folder in written:  # a read-only demo folder: no lock, marker or demo.json goes there
        if not os.access(folder, os.W_OK | os.X_OK):
            raise _unwritable(root, folder, "Permission denied")
    lock = root / MARKER_DIR / LOCK_FILE
    if lock.is_file():  # left by a run that ended without cleaning up, or held by one running
        _lock(root, lock).release()
    return tag


def _unwritable(root: Path, folder: Path, why: str) -> FrtcUserError:
    """The one line for an ``--output`` the demo cannot write into."""
    return FrtcUserError(
        f"--output {root}: cannot write into {folder} ({why}): make it writable or pass "
        "another --output"
    )


@contextlib.contextmanager
def _claim(root: Path, size: str) -> Iterator[None]:
    """Mark ``root`` as a demo of ``size`` (:func:`_refuse_other` first) and hold its lock while
    the block runs: a second demo run into the same folder is refused instead of cleaning the
    stages this one is writing."""
    tag = _refuse_other(root, size)
    try:
        tag.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FrtcUserError(f"--output {root}: cannot create it ({err.strerror})") from None
    lock = _lock(root, tag.parent / LOCK_FILE)
    try:
        try:
            if not tag.is_file() or tag.read_text() != size + "\n":
                tag.write_text(size + "\n")
        except OSError as err:
            raise _unwritable(root, tag.parent, err.strerror or str(err)) from None
        yield
    finally:
        lock.release(remove=True)


def _interruptible() -> contextlib.AbstractContextManager[None]:
    """``kill`` (SIGTERM) and a closed terminal (SIGHUP) stop the run as Ctrl-C does: the
    stage in progress ends through its own clean-up (its worker processes too, not orphaned
    and writing into a folder the next run deletes) and the demo ends with its one line."""
    from frtc_train.demo.stages import interrupt_on

    return interrupt_on(signal.SIGTERM, signal.SIGHUP)


def _lock(root: Path, path: Path) -> FolderLock:
    """Hold ``path``, the demo folder's lock; one line naming the holder when another has it."""
    try:
        return FolderLock(path)
    except OSError as err:  # read-only, not the user's, a full disk
        raise _unwritable(root, path.parent, err.strerror or str(err)) from None
    except LockHeldError as held:
        raise FrtcUserError(
            f"{root} is in use by another demo run ({held.holder}); wait for it to end or stop "
            "it, then run the same command again (finished stages are reused), or pass another "
            "--output"
        ) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; a user error or a failed stage ends with one line and exit status 2."""
    args = expand_home(build_parser().parse_args(argv))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        return run(args)
    except FrtcUserError as err:
        if args.debug or os.environ.get("FRTC_DEBUG") == "1":
            traceback.print_exc()
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return interrupted(f"{PROG}: interrupted; finished stages are reused next time")
    except BrokenPipeError:  # `--plan | head`: end quietly, as the frtc verbs do
        return stdout_closed()
    except Exception as err:
        if not came_from_interrupt(err):
            raise
        return interrupted(f"{PROG}: interrupted; finished stages are reused next time")

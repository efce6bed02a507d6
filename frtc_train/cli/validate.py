"""``frtc-train validate CHECKPOINT``: asynchronous execution modes x delays in the MuJoCo scene."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from frtc_data.cli.runner import seed_arg
from frtc_train.cli.scene_options import add_scene_options, check_env_options

EXPERT_HORIZON = 16  # the chunk length --expert plans by default (the demo policy's)
# options --expert has no use for (None or [] unless given; --videos 0): refused, not ignored
EXPERT_IGNORES = (
    "modes", "compare", "reuse", "videos", "backend", "option", "size", "jpeg_quality", "steps",
    "task",
)  # fmt: skip

if TYPE_CHECKING:
    from frtc_train.simeval.modes import ExecMode

HELP = (
    "compare asynchronous execution modes (sync, naive, FutureRTC, oracle, TE, RTC, ...) in MuJoCo"
)
EXAMPLE = (
    "frtc-train validate outputs/demo_adapter --delays 2 4 6 8 --episodes 50 --workers 2 "
    "--policy outputs/demo_policy/model"
)
RECIPE_FILE = "recipe.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """CHECKPOINT, delays, episodes, modes, workers, policy, output and loop options.

    The options a recipe's ``validate:`` section also sets take :class:`ValidateConfig`'s
    defaults.
    """
    from frtc_train.recipe.validate_section import (
        JPEG_QUALITY,
        RTC_BETA,
        TE_DECAY,
        ValidateConfig,
    )
    from frtc_train.simeval.modes import DEFAULT_VIDEO_MODES, MODES

    section = ValidateConfig()
    delays = " ".join(map(str, section.delays))

    parser.add_argument(
        "checkpoint",
        type=Path,
        nargs="?",
        default=None,
        help="exported adapter folder, or the adapter training run folder holding model/ "
        "(optional: without it, --policy runs the modes that need no adapter, e.g. "
        "--analysis misalignment)",
    )
    parser.add_argument(
        "--delays",
        type=int,
        nargs="+",
        default=list(section.delays),
        help=f"inference delays d in control steps ({delays})",
    )
    parser.add_argument(
        "--episodes", type=int, nargs="+", default=[section.episodes], metavar="N",
        help=f"episodes per mode and delay ({section.episodes}), or one count per --delays value "
        "(e.g. --delays 2 4 8 --episodes 50 50 100: the claims at the largest delay need more)",
    )  # fmt: skip
    parser.add_argument(
        "--modes",
        nargs="+",
        default=None,
        metavar="MODE",
        help=f"execution modes (default: all of {' '.join(MODES)})",
    )
    parser.add_argument(
        "--analysis",
        choices=["misalignment", "gap"],
        default=None,
        help="misalignment: the 4 stale/true observation x state pairs under "
        "A[0:K] and A[d:d+K]; gap: futurertc with the true state, each camera's true latent, "
        "that camera with only the robot or only the objects at the handoff (built-in scene), "
        "all of them, or matched noise in place of the adapter's (where its gap to oracle comes "
        "from; needs the adapter). Instead of the modes unless --modes is given",
    )
    parser.add_argument(
        "--expert",
        choices=["steady", "human"],
        default=None,
        metavar="OPERATOR",
        help="with --analysis misalignment: the table from the built-in scene's scripted "
        "teleoperator run ahead as a perfect-forecast chunker (steady or human; no policy, no "
        "training) instead of a policy: is the scene itself in FutureRTC's regime?",
    )
    parser.add_argument(
        "--horizon",
        type=int,
        default=None,
        metavar="H",
        help=f"with --expert: the chunk length H the expert plans ({EXPERT_HORIZON}, the demo "
        "policy's)",
    )
    parser.add_argument(
        "--delay-free",
        type=int,
        default=None,
        metavar="N",
        help="also run sync at d = 0 (no delay, no stall: the paper's Sync. reference) for N "
        "episodes (default: the largest delay's count with --analysis misalignment, else 0)",
    )
    parser.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="LABEL=DIR",
        help="another adapter (e.g. trained without L_policy); adds futurertc[LABEL] (repeatable)",
    )
    parser.add_argument(
        "--workers", type=int, default=section.workers,
        help=f"parallel processes ({section.workers})",
    )  # fmt: skip
    parser.add_argument(
        "--reuse",
        type=Path,
        default=None,
        metavar="DIR",
        help="an earlier validate output folder: take over its episodes where this run would "
        "repeat them exactly (same policy files, settings, code; modes without an adapter)",
    )
    parser.add_argument(
        "--batch", type=int, default=section.batch, metavar="N",
        help=f"episodes of one mode and delay run side by side in a process, their policy calls "
        f"batched ({section.batch}; 1: one at a time; results do not depend on --workers)",
    )  # fmt: skip
    parser.add_argument(
        "--policy",
        type=Path,
        default=None,
        help="frozen policy checkpoint (default: the run's recipe.yaml policy)",
    )
    parser.add_argument(
        "--backend", default=None,
        help="policy backend: demo, smolvla, pi05 (default: the run recipe's, else a LeRobot "
        "--policy checkpoint's type, else demo)",
    )  # fmt: skip
    parser.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE",
        help="policy option (VALUE parsed as JSON) over the run's recipe policy.options, e.g. "
        "--option vlm=ckpt/SmolVLM2-500M --option tokenizer=ckpt/paligemma --option dtype=bfloat16",
    )  # fmt: skip
    parser.add_argument(
        "--output",
        type=Path,
        default=None,
        help="output folder (default: validation/ next to the adapter)",
    )
    parser.add_argument(
        "--execute", type=int, default=section.execute,
        help=f"actions K executed per chunk ({section.execute})",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=seed_arg, default=section.seed, help=f"scene seed ({section.seed})"
    )
    parser.add_argument("--steps", type=int, default=None, help="Euler steps (policy default)")
    parser.add_argument(
        "--max-seconds", type=float, default=section.max_seconds,
        help=f"episode time-out ({section.max_seconds:g})",
    )  # fmt: skip
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=None,
        metavar=("H", "W"),
        help="camera size (default: the policy's training frames)",
    )
    parser.add_argument(
        "--jpeg-quality",
        type=int,
        default=None,
        help=f"observe through a JPEG round trip like the recordings ({JPEG_QUALITY}; 0: raw; "
        "built-in scene only)",
    )
    parser.add_argument(
        "--te-decay", type=float, default=TE_DECAY, help=f"TE weight decay m ({TE_DECAY:g})"
    )
    parser.add_argument(
        "--rtc-beta", type=float, default=RTC_BETA, help=f"RTC guidance clip ({RTC_BETA:g})"
    )
    parser.add_argument(
        "--noise-scale", type=float, default=1.0, metavar="S",
        help="scale of the flow's initial noise (1: the policy's own sampling; 0: deterministic "
        "chunks, the same inputs give the same chunk)",
    )  # fmt: skip
    parser.add_argument(
        "--task",
        default=None,
        help="language instruction sent with every chunk (default: the scene's preset task; "
        "with --env, the env's own, e.g. LeRobot's MetaWorld task description)",
    )
    parser.add_argument(
        "--no-errors",
        action="store_true",
        help="skip the oracle look-ahead that measures latent/state errors",
    )
    add_scene_options(
        parser,
        "validate in an env by name through LeRobot's env config (e.g. metaworld:push-v3) "
        "instead of the built-in scene; episodes end at its episode limit",
    )
    parser.add_argument(
        "--videos", type=int, default=section.videos, metavar="N",
        help="side-by-side videos of the first N initial states at the largest delay (0: none)",
    )  # fmt: skip
    parser.add_argument(
        "--video-modes", nargs="+", default=list(DEFAULT_VIDEO_MODES), metavar="MODE",
        help=f"the modes in the videos, those validated ({' '.join(DEFAULT_VIDEO_MODES)})",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _delay_free(args: argparse.Namespace) -> int:
    """Episodes of the delay-free reference: ``--delay-free``, else the analysis' default."""
    if args.delay_free is not None:
        return int(args.delay_free)
    modes = list(args.modes or [])
    if args.analysis != "misalignment" or ("sync" in modes and 0 in args.delays):
        return 0  # (--modes sync --delays 0: the grid runs the reference itself)
    counts, delays = list(args.episodes), list(args.delays)
    per_delay = len(counts) > 1 and len(counts) == len(delays)
    return int(counts[delays.index(max(delays))] if per_delay else max(counts))


def section_args(
    section: Any, run_dir: Path, backend: str | None, checkpoint: str | None
) -> argparse.Namespace:
    """The :func:`run` options a recipe's ``validate:`` section (a ``ValidateConfig``) describes
    for the run folder ``run_dir`` and the recipe's frozen policy; the rest keep their defaults."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([str(run_dir)])
    args.delays, args.episodes, args.modes = list(section.delays), [section.episodes], section.modes
    args.analysis, args.workers, args.execute = section.analysis, section.workers, section.execute
    args.batch = section.batch
    args.seed, args.max_seconds, args.videos = section.seed, section.max_seconds, section.videos
    args.output = Path(section.output) if section.output else run_dir / "validation"
    args.scene = section.scene
    args.compare = [f"{label}={folder}" for label, folder in section.compare.items()]
    args.backend = backend
    args.policy = Path(checkpoint) if checkpoint else None
    return args


def resolve_adapter(path: Path) -> tuple[Path, Path | None]:
    """``(adapter folder, run folder or None)`` from an adapter folder or a run folder."""
    from frtc_data.errors import FrtcUserError
    from frtc_train.adapter.model import CONFIG_FILE

    for candidate in (path, path / "model"):
        if (candidate / CONFIG_FILE).is_file():
            runs = (candidate.parent, candidate.parent.parent.parent)  # run/model, .../step_N/model
            run = next((p for p in runs if (p / RECIPE_FILE).is_file()), None)
            return candidate, run
    missing = "" if path.exists() else " (no such folder)"
    raise FrtcUserError(
        f"{path} holds no exported adapter ({CONFIG_FILE}){missing}; pass the adapter folder or "
        "the training run folder (its model/ is the export)"
    )


def adapter_cameras(adapter_dir: Path) -> list[str]:
    """The camera keys an exported adapter predicts (from its config, no weights loaded)."""
    from frtc_train.adapter import FutureRTCAdapter

    return list(FutureRTCAdapter.load_config(adapter_dir).camera_keys)


def check_reveal(mode: ExecMode, cameras: list[str], env: str | None = None) -> None:
    """A gap mode that reveals a camera names one of the adapter's ``cameras``; one that
    pictures the robot and the objects apart runs in the built-in scene (no ``env``)."""
    from frtc_data.errors import FrtcUserError, did_you_mean
    from frtc_train.runtime.reveal import mixed_part
    from frtc_train.simeval.modes import camera_name, gap_modes

    part, kind = mixed_part(mode.reveal)
    if part is not None and env:
        raise FrtcUserError(
            f"mode {mode.name} pictures the robot and the objects at different moments, which "
            f"only the built-in MuJoCo scene can; drop it from --modes for --env {env}"
        )
    if not kind.startswith("camera:"):
        return
    name = kind.removeprefix("camera:")
    names = [camera_name(k) for k in cameras]
    if name not in names and name not in cameras:
        hint = did_you_mean(mode.name, gap_modes(cameras) + [f"futurertc/true_{n}" for n in names])
        raise FrtcUserError(
            f"mode {mode.name}: the adapter has no camera '{name}'{hint}; its cameras are "
            f"{', '.join(names)}"
        )


def check_scene_actions(adapters: dict[str, Any], scene: str, compare: dict[str, str]) -> None:
    """Refuse an adapter (``""`` the main one, else a ``--compare`` label) whose roll-forward
    reads another kind of action than the built-in ``scene`` takes: a VLA records no training
    scene, so without ``--scene`` one trained on relative actions would run in ``push``."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.sim.scenes import SCENES, scene_variant
    from frtc_train.adapter.action_space import MODE_OF, ROBOT_ACTION_SPACES

    def mode_of(name: str) -> str | None:
        space = ROBOT_ACTION_SPACES.get(scene_variant(name).robot_type)
        return None if space is None else MODE_OF[space]

    for label, adapter in adapters.items():
        mode = adapter.rollforward.name
        if mode_of(scene) in (None, mode):
            continue
        fits = [name for name in SCENES if mode_of(name) == mode]
        where = f"--compare {label}={compare[label]}: " if label else ""
        fix = f"pass --scene {' or '.join(fits)}" if fits else "validate it in its own env"
        raise FrtcUserError(
            f"{where}the adapter rolls the state forward with {mode} actions but the {scene} "
            f"scene takes {scene_variant(scene).control} joint targets; {fix} (the scene of "
            "its training data)"
        )


def resolve_policy(args: argparse.Namespace, run: Path | None) -> tuple[str, Path]:
    """``(backend, checkpoint)`` from ``--policy``/``--backend`` or the run's recipe.yaml."""
    import yaml

    from frtc_data.errors import FrtcUserError

    recipe: dict[str, Any] = {}
    if run is not None:
        loaded = yaml.safe_load((run / RECIPE_FILE).read_text()) or {}
        recipe = loaded.get("policy") or {}
    checkpoint = args.policy or (
        Path(recipe["checkpoint"]).expanduser() if recipe.get("checkpoint") else None
    )  # a run saved before recipes expanded ~ keeps it in recipe.yaml
    if checkpoint is None:
        raise FrtcUserError("no frozen policy: pass --policy DIR (the policy the adapter serves)")
    if not checkpoint.exists():
        raise FrtcUserError(f"policy checkpoint {checkpoint} does not exist; pass --policy DIR")
    backend = args.backend or recipe.get("backend") or checkpoint_backend(checkpoint) or "demo"
    return backend, checkpoint


def checkpoint_backend(policy: Path) -> str | None:
    """The backend of a LeRobot SmolVLA / pi0.5 checkpoint (its config's ``type``; another
    LeRobot type is refused), None for anything else (frtc's demo policy)."""
    from frtc_data.encoders.lerobot_checkpoint import FRTC_BACKENDS, lerobot_policy_type
    from frtc_data.errors import FrtcUserError

    found = lerobot_policy_type(policy)
    if found is not None and found not in FRTC_BACKENDS:
        raise FrtcUserError(
            f"--policy {policy} holds a LeRobot '{found}' policy: frtc runs LeRobot SmolVLA "
            "(smolvla) and pi0.5 (pi05) checkpoints and its own demo policy only"
        )
    return found


def policy_options(args: argparse.Namespace, run: Path | None, backend: str) -> dict[str, Any]:
    """The frozen policy's builder options: the run's recipe ``policy.options`` when it trained
    this backend (where a VLA's VLM or tokenizer lives offline, its ``dtype``; not its
    ``device``), updated by ``--option KEY=VALUE``."""
    import yaml

    from frtc_data.cli.cache_latents import parse_options
    from frtc_data.errors import FrtcUserError

    options: dict[str, Any] = {}
    if run is not None:
        recipe = (yaml.safe_load((run / RECIPE_FILE).read_text()) or {}).get("policy") or {}
        if (recipe.get("backend") or "demo") == backend:
            options = {k: v for k, v in (recipe.get("options") or {}).items() if k != "device"}
    given = parse_options(args.option)
    if "task" in given:
        raise FrtcUserError("--option task=... is a flag of validate: pass --task instead")
    return {**options, **given}


def parse_compare(items: list[str]) -> dict[str, str]:
    """``["LABEL=DIR", ...]`` -> ``{label: adapter folder}`` (each folder checked)."""
    from frtc_data.errors import FrtcUserError

    out: dict[str, str] = {}
    for item in items:
        label, sep, folder = item.partition("=")
        if not sep or not label or not folder or "[" in label or "]" in label:
            raise FrtcUserError(f"--compare {item!r} must be LABEL=DIR (a plain label)")
        if label in out:
            raise FrtcUserError(
                f"--compare {item}: the label '{label}' is given twice; give each compared "
                "adapter its own label"
            )
        try:
            out[label] = str(resolve_adapter(Path(folder))[0])
        except FrtcUserError as err:
            raise FrtcUserError(f"--compare {item}: {err}") from err
    return out


def _progress(quiet: bool) -> Any:
    started = time.perf_counter()
    last = [0.0]

    def report(done: int, total: int) -> None:
        now = time.perf_counter()
        if quiet or (now - last[0] < 5.0 and done < total):
            return
        last[0] = now
        print(f"validate: {done}/{total} episodes, {now - started:.0f} s", file=sys.stderr)

    return report


def run_expert(args: argparse.Namespace) -> int:
    """``--expert``: the misalignment rows of the perfect-forecast chunker, validate's outputs."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.sim.scenes import DEFAULT_SCENE, scene_variant
    from frtc_train.simeval.expert import EXPERT_MODES, expert_misalignment, expert_settings
    from frtc_train.simeval.report import check_output, write_outputs

    if args.analysis != "misalignment" or args.checkpoint or args.policy or args.env:
        raise FrtcUserError(
            "--expert runs the misalignment analysis of the built-in scene without a policy: "
            "pass --analysis misalignment and no CHECKPOINT, --policy or --env"
        )
    ignored = [
        f"--{name.replace('_', '-')}" for name in EXPERT_IGNORES
        if getattr(args, name) not in (None, []) and (name != "videos" or args.videos)
    ]  # fmt: skip
    if ignored:  # they were silently ignored: the table would not be what they asked for
        raise FrtcUserError(
            f"{ignored[0]} does not apply to --expert (its table runs the expert's "
            f"{len(EXPERT_MODES)} misalignment rows and sync at d = 0 in one process, from the "
            "simulator's state): drop it, or validate a policy instead of --expert"
        )
    scene = scene_variant(args.scene or DEFAULT_SCENE).name
    horizon = EXPERT_HORIZON if args.horizon is None else args.horizon
    counts = list(args.episodes)
    if len(counts) != 1:
        raise FrtcUserError("--expert takes one --episodes count (every cell costs ~1 s)")
    settings = expert_settings(
        scene, args.expert, list(args.delays), counts[0], execute=args.execute,
        horizon=horizon, seed=args.seed, max_seconds=args.max_seconds,
    )  # fmt: skip
    if args.delay_free is not None:
        settings.delay_free = int(args.delay_free)
    output = args.output or Path("outputs") / f"expert_{scene}_{args.expert}"
    check_output(output)
    started = time.perf_counter()
    results = expert_misalignment(settings, args.expert, horizon)
    results["wall_s"] = time.perf_counter() - started
    paths = write_outputs(results, output)
    print(paths["markdown"].read_text())
    print(f"wrote {', '.join(str(p) for p in paths.values())} in {results['wall_s']:.0f} s")
    return 0


def run(args: argparse.Namespace) -> int:
    """Resolve models, run every (mode, delay, episode), write and print the results; the
    process gets back its torch thread count (validation runs on one)."""
    import torch

    threads = torch.get_num_threads()
    try:
        return _run(args)
    finally:  # an in-process caller (the demo, a notebook) trains on all of them after
        torch.set_num_threads(threads)


def _run(args: argparse.Namespace) -> int:
    import torch

    if args.expert:
        return run_expert(args)

    from frtc_data.errors import FrtcUserError
    from frtc_train.recipe.validate_section import JPEG_QUALITY
    from frtc_train.simeval.envs import check_policy_rate
    from frtc_train.simeval.modes import DEFAULT_MODES, gap_modes, misalignment_modes, resolve_modes
    from frtc_train.simeval.report import check_output, write_outputs
    from frtc_train.simeval.sync_eval import resolve_scene
    from frtc_train.simeval.validation import (
        ValidationSettings,
        available_cpus,
        load_models,
        run_validation,
    )
    from frtc_train.simeval.videos import Clips

    def needs_adapter(name: str) -> bool:
        return resolve_modes([name], tuple(compare))[0].needs_adapter_folder

    check_env_options(args)  # before the models load
    if args.horizon is not None:
        raise FrtcUserError(
            "--horizon sets the chunk the --expert plans; a policy's chunk length is its own: "
            "drop --horizon, or add --expert"
        )
    torch.set_num_threads(1)  # tiny per-step inference: threads only contend
    adapter_dir, run_dir = (
        (None, None) if args.checkpoint is None else resolve_adapter(args.checkpoint)
    )
    backend, policy_dir = resolve_policy(args, run_dir)
    model_dir = adapter_dir or Path(policy_dir)  # a policy given as one of its files: its folder
    model_dir = model_dir.parent if model_dir.is_file() else model_dir
    output = args.output or model_dir.parent / "validation"
    check_output(output)  # a file in the way fails now, not after every episode
    compare = parse_compare(args.compare)
    defaults = [m for m in DEFAULT_MODES if adapter_dir is not None or not needs_adapter(m)]
    modes = list(args.modes) if args.modes else ([] if args.analysis else defaults)
    # each --compare label adds futurertc[LABEL] after futurertc (or last), unless --modes
    # already names a mode of that adapter (futurertc[LABEL], scm[LABEL])
    added = [
        f"futurertc[{label}]" for label in compare if not any(f"[{label}]" in m for m in modes)
    ]
    at = modes.index("futurertc") + 1 if "futurertc" in modes else len(modes)
    modes[at:at] = added
    if args.analysis == "misalignment":
        modes += [m for m in misalignment_modes() if m not in modes]
    cameras = [] if adapter_dir is None else adapter_cameras(adapter_dir)
    if args.analysis == "gap":
        if adapter_dir is None:
            raise FrtcUserError(
                "--analysis gap reveals the adapter's inputs one at a time: pass the adapter "
                "CHECKPOINT"
            )
        every = gap_modes(cameras, mixed=not args.env)
        modes += [m for m in ("futurertc", *every, "oracle") if m not in modes]
    if adapter_dir is None:
        adapted = [m for m in modes if needs_adapter(m)]
        if adapted:
            raise FrtcUserError(
                f"mode {adapted[0]} needs an adapter: pass the adapter CHECKPOINT (or drop it "
                "from --modes)"
            )
    for mode in resolve_modes(modes, tuple(compare)):
        check_reveal(mode, cameras, args.env)
    try:
        resolve_modes(args.video_modes, tuple(compare))
    except FrtcUserError as err:
        raise FrtcUserError(f"--video-modes: {err}") from err
    settings = ValidationSettings(
        policy_backend=backend, policy_dir=str(policy_dir),
        policy_options=policy_options(args, run_dir, backend),
        adapter_dir=None if adapter_dir is None else str(adapter_dir),
        modes=modes, delays=list(args.delays), episodes=max(args.episodes),
        episodes_per_delay=None if len(args.episodes) == 1 else list(args.episodes),
        execute=args.execute,
        seed=args.seed, steps=args.steps, max_seconds=args.max_seconds,
        jpeg_quality=(JPEG_QUALITY if args.jpeg_quality is None else args.jpeg_quality) or None,
        te_decay=args.te_decay, rtc_beta=args.rtc_beta,
        noise_scale=args.noise_scale,
        measure_errors=not args.no_errors, compare=compare, videos=args.videos,
        video_modes=list(args.video_modes), env=args.env,
        delay_free=_delay_free(args), batch=args.batch,
    )  # fmt: skip
    if args.env:
        from frtc_data.envs import parse_env_name

        parse_env_name(args.env)  # a bad name fails before the models load
        settings.jpeg_quality = None  # the env's frames are observed as rendered
    models = load_models(settings)
    check_policy_rate(models[0], settings)
    size = args.size or getattr(models[0], "frame_size", None) or [96, 96]
    settings.image_size = [int(size[0]), int(size[1])]
    if not args.env:
        settings.scene = resolve_scene(models[0], args.scene).name
        check_scene_actions(models[1], settings.scene, compare)
    settings.use_task(args.task)  # else the env's own instruction or the scene preset's task
    if args.workers > available_cpus() and not args.quiet:
        print(
            f"validate: --workers {args.workers} is above the {available_cpus()} CPUs here; "
            f"running at most {available_cpus()} worker processes",
            file=sys.stderr,
        )
    started = time.perf_counter()
    clips: Clips = {}
    results = run_validation(
        settings, workers=args.workers, models=models,
        progress=_progress(args.quiet), clips=clips, reuse=args.reuse,
    )  # fmt: skip
    results["wall_s"] = time.perf_counter() - started
    if "reused" in results:
        print(_reused_line(results["reused"]))
    paths = write_outputs(results, output, clips)
    print(paths["markdown"].read_text())
    print(f"wrote {', '.join(str(p) for p in paths.values())} in {results['wall_s']:.0f} s")
    if results["videos"]:
        print("videos: " + ", ".join(str(output / v) for v in results["videos"]))
    return 0


def _reused_line(reused: dict[str, Any]) -> str:
    """What ``--reuse`` took over (or why nothing)."""
    if reused["refused"] is not None:
        return f"reused nothing from {reused['from']}: {reused['refused']}"
    return f"reused {reused['episodes']} episodes from {reused['from']}"

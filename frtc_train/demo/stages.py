"""The demo's nine stages, each a call of a public ``frtc-data`` / ``frtc-train`` verb.

Layout of the demo folder ``ROOT``::

    recordings/        record-sim output (one .mcap per episode, record_sim.json)
    dataset/           LeRobot v3 dataset (convert --preset frtc-sim)
    convert_report.json
    policy/            demo policy training run (model/ is the frozen policy)
    cache/             latent cache of the policy's encoder
    adapter/           adapter training run (model/ is the exported adapter)
    ablation/          the same adapter trained without L_policy (the ablation's +OPM row)
    misalignment/      the frozen policy's misalignment table (validate --analysis misalignment)
    validation/        results.json, results.csv, results.md, *.png, videos/
    gap/               where futurertc's gap to oracle comes from (validate --analysis gap)
    stages/<name>.json stage markers (see frtc_train.demo.reuse)
    stages/size        which demo the folder holds (size and scene, or env)
    stages/.frtc-demo.lock  held by the demo run using the folder
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml

from frtc_data.errors import FrtcUserError
from frtc_train.demo.scenes import DEFAULT_DEMO_SCENE, DemoScene, get_demo_scene
from frtc_train.demo.sizes import DemoSize
from frtc_train.demo.stage import Stage

# The recipes ship inside the package (package data); in a source checkout frtc_train/recipes
# is a link to recipes/, resolved so the demo shows and fingerprints recipes/NAME.yaml.
RECIPES = (Path(__file__).resolve().parents[1] / "recipes").resolve()
POLICY_RECIPE = "demo_policy.yaml"
ADAPTER_RECIPE = "demo_adapter.yaml"
RECORD_SEED = 0
# what an exported policy / adapter folder holds (all of it: a removed weights file reruns)
POLICY_FILES = ("config.json", "model.safetensors", "stats.json")
ADAPTER_FILES = ("adapter_config.json", "adapter.safetensors")
ABLATION_LABEL = "no_lpolicy"  # validate's futurertc[no_lpolicy] row: no L_policy, no L_readout


@dataclass(frozen=True)
class DemoPaths:
    """Where each stage of the demo in ``root`` writes."""

    root: Path

    @property
    def recordings(self) -> Path:
        return self.root / "recordings"

    @property
    def dataset(self) -> Path:
        return self.root / "dataset"

    @property
    def convert_report(self) -> Path:
        return self.root / "convert_report.json"

    @property
    def policy(self) -> Path:
        return self.root / "policy"

    @property
    def cache(self) -> Path:
        return self.root / "cache"

    @property
    def adapter(self) -> Path:
        return self.root / "adapter"

    @property
    def ablation(self) -> Path:
        return self.root / "ablation"

    @property
    def validation(self) -> Path:
        return self.root / "validation"

    @property
    def misalignment(self) -> Path:
        return self.root / "misalignment"

    @property
    def gap(self) -> Path:
        return self.root / "gap"


def build_stages(
    size: DemoSize,
    root: Path,
    *,
    device: str = "auto",
    quiet: bool = False,
    scene: str = DEFAULT_DEMO_SCENE,
    policy_set: list[str] | None = None,
    adapter_set: list[str] | None = None,
) -> list[Stage]:
    """record -> convert -> policy -> misalignment -> cache -> adapter -> ablation -> validate
    -> gap under ``root``.

    ``policy_set``/``adapter_set``: recipe overrides applied after the scene's and the size's.
    """
    p, s = DemoPaths(root), get_demo_scene(scene)
    check_overrides(policy_set or [], adapter_set or [])
    policy = [*s.policy, *size.policy, *(policy_set or [])]
    adapter = [*s.adapter, *size.adapter, *(adapter_set or [])]
    return [
        _record(size, s, p, quiet),
        _convert(size, s, p, quiet),
        policy_stage(p, device, quiet, size.workers, policy),
        _misalignment(size, s, p, quiet),
        cache_stage(p, device, quiet),
        adapter_stage(p, device, quiet, size.workers, adapter),
        adapter_stage(p, device, quiet, size.workers, adapter, True),
        _validate(size, s, p, quiet),
        _gap(size, s, p, quiet),
    ]


def _record(size: DemoSize, scene: DemoScene, p: DemoPaths, quiet: bool) -> Stage:
    argv = ["record-sim", "--scene", scene.name, "--episodes", str(size.episodes)]
    argv += ["--output", str(p.recordings)]
    argv += ["--size", *map(str, size.image_size), "--seed", str(RECORD_SEED)]
    argv += ["--workers", str(size.workers), "--overwrite", *scene.record]
    return Stage(
        name="record", title="record simulated teleop episodes",
        run=_frtc_data(lambda: argv + _flag(quiet, "--quiet")), command=_show("frtc-data", argv),
        config=_config(p, argv), outputs=(p.recordings / "record_sim.json", p.recordings),
        clean=(p.recordings,), requires=("frtc_data.cli.record_sim", "frtc_data.sim"),
    )  # fmt: skip


def _convert(size: DemoSize, scene: DemoScene, p: DemoPaths, quiet: bool) -> Stage:
    tail = ["--preset", scene.variant.preset, "--output", str(p.dataset)]
    tail += ["--report", str(p.convert_report)]
    tail += ["--workers", str(size.workers)]

    def run() -> int:
        # convert's own summary has a block per episode: print one line instead
        inputs = sorted(str(path) for path in p.recordings.glob("episode_*"))
        status = _frtc_data(lambda: ["convert", *inputs, *tail, "--quiet"])()
        if status == 0 and not quiet:
            print(_convert_line(p.convert_report), flush=True)
        return status

    shown = ["convert", str(p.recordings / "episode_*"), *tail]
    return Stage(
        name="convert", title="convert the recordings to a LeRobot dataset",
        run=run, command=_show("frtc-data", shown), config=_config(p, shown),
        outputs=(p.dataset / "meta" / "info.json", p.dataset, p.convert_report),
        clean=(p.dataset, p.convert_report), upstream=("record",),
        requires=("frtc_data.cli.convert",),
    )  # fmt: skip


def policy_stage(
    p: DemoPaths,
    device: str,
    quiet: bool,
    workers: int,
    overrides: list[str],
    data_stage: str = "convert",
    title: str = "train the demo policy",
) -> Stage:
    """Train the demo policy on ``p.dataset`` (made by the stage ``data_stage``) with the
    shipped recipe and ``overrides``."""
    recipe = _recipe(POLICY_RECIPE)

    def arguments(device: str) -> list[str]:
        argv = [str(recipe), f"output_dir={p.policy}", f"data.dataset={p.dataset}"]
        return [*argv, f"device={device}", *overrides]

    argv, digest = arguments(device), recipe_digest(recipe)
    _check_recipe(argv, "--policy-set")
    return Stage(
        name="policy", title=title,
        run=_trainer(lambda: argv + _flag(quiet, "train.progress=false"), workers, device),
        command=_show("frtc-train", argv),
        config={**_config(p, arguments(device_key(device))), "recipe_settings": digest},
        outputs=tuple(p.policy / "model" / name for name in POLICY_FILES), clean=(p.policy,),
        upstream=(data_stage,),
        resumable=True,
        requires=("frtc_train.policies.demo_policy.task", "frtc_train.policies.demo_policy.model"),
    )  # fmt: skip


def cache_stage(p: DemoPaths, device: str, quiet: bool, data_stage: str = "convert") -> Stage:
    """Cache the policy encoder's latents of ``p.dataset`` (made by ``data_stage``)."""
    argv = ["cache-latents", str(p.dataset), "--encoder", "demo"]
    argv += ["--checkpoint", str(p.policy / "model"), "--output", str(p.cache)]
    return Stage(
        name="cache", title="cache the policy encoder's latents",
        run=_frtc_data(lambda: [*argv, "--device", device, *_flag(quiet, "--no-progress")]),
        command=_show("frtc-data", [*argv, "--device", device]),
        config=_config(p, [*argv, "--device", device_key(device)]),
        outputs=(p.cache / "manifest.json", p.cache / "stats.json", p.cache), clean=(p.cache,),
        upstream=(data_stage, "policy"), resumable=True,
        requires=("frtc_data.cli.cache_latents", "frtc_data.encoders.demo"),
    )  # fmt: skip


def adapter_stage(
    p: DemoPaths,
    device: str,
    quiet: bool,
    workers: int,
    overrides: list[str],
    ablation: bool = False,
) -> Stage:
    """Train the adapter on ``p.cache`` with the shipped recipe and ``overrides`` (``ablation``:
    the same without the policy-consistency terms, ``loss.policy=0 loss.readout=0``: the
    paper's +OPM row, L_state + L_obs only)."""
    recipe = _recipe(ADAPTER_RECIPE)
    out = p.ablation if ablation else p.adapter

    def arguments(device: str) -> list[str]:
        argv = [str(recipe), f"output_dir={out}", f"data.cache={p.cache}"]
        argv += [f"policy.checkpoint={p.policy / 'model'}", f"device={device}", *overrides]
        argv += ["validate.enabled=false"]  # the demo validates both adapters in its own stage
        return argv + (["loss.policy=0", "loss.readout=0"] if ablation else [])

    argv, digest = arguments(device), recipe_digest(recipe)
    _check_recipe(argv, "--adapter-set")
    title = "train the adapter"
    title += " without L_policy and L_readout (ablation)" if ablation else ""
    return Stage(
        name="ablation" if ablation else "adapter", title=title,
        run=_trainer(lambda: argv + _flag(quiet, "train.progress=false"), workers, device),
        command=_show("frtc-train", argv),
        config={**_config(p, arguments(device_key(device))), "recipe_settings": digest},
        outputs=tuple(out / "model" / name for name in ADAPTER_FILES), clean=(out,),
        upstream=("cache", "policy"), resumable=True,
        requires=("frtc_train.trainer", "frtc_train.adapter"),
    )  # fmt: skip


def _misalignment(size: DemoSize, scene: DemoScene, p: DemoPaths, quiet: bool) -> Stage:
    """The paper's misalignment table with the frozen policy alone: is the scene in the regime
    where predicting the execution-time observation can pay off (before any adapter)?"""
    argv = ["validate", "--policy", str(p.policy / "model"), "--scene", scene.name]
    argv += ["--analysis", "misalignment", "--modes", "sync"]
    argv += ["--output", str(p.misalignment), "--workers", str(size.workers), *size.misalignment]
    title = "misalignment analysis of the frozen policy (no adapter)"
    return _validate_stage("misalignment", title, argv, p, p.misalignment, ("policy",), quiet)


def _validate(size: DemoSize, scene: DemoScene, p: DemoPaths, quiet: bool) -> Stage:
    argv = ["validate", str(p.adapter), "--policy", str(p.policy / "model")]
    argv += ["--scene", scene.name]
    argv += ["--compare", f"{ABLATION_LABEL}={p.ablation}"]
    # sync, stale, naive_async and oracle are rows the misalignment stage already ran, episode
    # for episode: validate takes them over (frtc_train.simeval.reuse) instead of repeating them
    argv += ["--reuse", str(p.misalignment)]
    argv += ["--output", str(p.validation), "--workers", str(size.workers), *size.validate]
    argv += ["--videos", str(size.videos)]
    title = "validate asynchronous execution in MuJoCo"
    upstream = ("adapter", "ablation", "policy", "misalignment")  # --reuse takes its rows
    return _validate_stage("validate", title, argv, p, p.validation, upstream, quiet)


def _gap(size: DemoSize, scene: DemoScene, p: DemoPaths, quiet: bool) -> Stage:
    """``futurertc`` with each of the adapter's predictions replaced by the oracle's true input
    in turn: which prediction costs the time ``futurertc`` needs more than ``oracle``."""
    argv = ["validate", str(p.adapter), "--policy", str(p.policy / "model")]
    argv += ["--scene", scene.name, "--analysis", "gap", "--reuse", str(p.validation)]
    argv += ["--output", str(p.gap), "--workers", str(size.workers), *size.gap]
    title = "where futurertc's gap to oracle comes from"
    return _validate_stage("gap", title, argv, p, p.gap, ("adapter", "policy", "validate"), quiet)


def _validate_stage(
    name: str, title: str, argv: list[str], p: DemoPaths, out: Path, upstream: tuple[str, ...],
    quiet: bool,
) -> Stage:  # fmt: skip
    """A stage that runs ``frtc-train validate argv`` into ``out``."""
    return Stage(
        name=name, title=title, run=_frtc_train(lambda: argv + _flag(quiet, "--quiet")),
        command=_show("frtc-train", argv), config=_config(p, argv),
        outputs=(out / "results.json", out / "results.md"), clean=(out,), upstream=upstream,
        requires=("frtc_train.cli.validate", "frtc_train.simeval"),
    )  # fmt: skip


def _convert_line(report_path: Path) -> str:
    """One line from convert's report: episodes, frames, stale ticks, dropped episodes."""
    report = json.loads(report_path.read_text())
    episodes = report.get("episodes", [])
    frames = sum(int(e.get("frames", 0)) for e in episodes)
    stale = sum(int(e.get("stale_ticks", 0)) for e in episodes)
    dropped = len(report.get("dropped_episodes", []) or [])
    return (
        f"converted {len(episodes)} episodes ({frames} frames at {report.get('fps')} fps), "
        f"{stale} stale ticks, {dropped} dropped; report {report_path}"
    )


def _frtc_data(argv: Callable[[], list[str]]) -> Callable[[], int]:
    def run() -> int:
        from frtc_data.cli.main import main

        with torch_threads_kept():
            return main(argv())

    return run


def _frtc_train(argv: Callable[[], list[str]]) -> Callable[[], int]:
    def run() -> int:
        from frtc_train.cli.main import main

        with torch_threads_kept():
            return main(argv())

    return run


@contextlib.contextmanager
def torch_threads_kept() -> Iterator[None]:
    """Run an in-process stage and give the process back with the torch thread count it had.

    ``validate`` leaves torch at one thread: without this the stages after it (cache, the two
    adapters) would run on one thread in a run that validated first, on all of them in a run
    that reused the validation (a resumed demo), and train other weights, so a resumed demo
    would not end with the figures of an uninterrupted one."""
    import torch

    threads = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _trainer(argv: Callable[[], list[str]], workers: int, device: str) -> Callable[[], int]:
    """``frtc-train`` in this process, or, on a CPU-only machine with ``workers`` > 1, under
    torchrun with one single-threaded rank per worker (on a few cores that trains ~1.5x faster
    than one process using every core: no OpenMP spin-waiting)."""
    if workers < 2 or not _cpu_only(device):
        return _frtc_train(argv)

    def run() -> int:
        command = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
        command += ["--nproc-per-node", str(workers), "-m", "frtc_train.cli.main", *argv()]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        return run_process_group(command, env)

    return run


def run_process_group(command: list[str], env: dict[str, str]) -> int:
    """Run ``command`` in its own process group and wait; if this process is interrupted (or
    fails) while waiting, the whole group ends with it: torchrun's ranks are its children,
    and killing torchrun alone would leave them training on. ``kill`` (SIGTERM) and a closed
    terminal (SIGHUP) count as an interruption: the group is in a session of its own, so they
    do not reach it, and this process would otherwise end without stopping it."""
    process: subprocess.Popen[bytes] | None = None
    try:  # the handlers first: a signal right after the start still ends the group
        with interrupt_on(signal.SIGTERM, signal.SIGHUP):
            process = subprocess.Popen(command, env=env, start_new_session=True)
            return process.wait()
    except BaseException:
        if process is None:
            raise
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
        raise


@contextlib.contextmanager
def interrupt_on(*signals: signal.Signals) -> Iterator[None]:
    """Turn ``signals`` into :class:`KeyboardInterrupt` while the block runs, then restore the
    previous handlers. Only signals whose default action (ending the process) is in force: one
    that is ignored (``nohup``) or handled stays so; and only in the main thread, where Python
    can install handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    default = [s for s in signals if signal.getsignal(s) == signal.SIG_DFL]
    previous = {s: signal.signal(s, interrupt) for s in default}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def device_key(device: str) -> str:
    """``device`` as the training and caching stages' fingerprints hold it: ``auto`` when it is
    the device ``auto`` picks on this machine (so ``--device cpu`` on a CPU-only machine reuses
    the stages of a default run instead of training them again), else the device it resolves
    to. A name torch does not know or a device the machine lacks is one line, here, before any
    stage runs (not when the first training stage starts)."""
    from frtc_data.devices import checked_device

    chosen = checked_device(device, per_rank=True)
    return "auto" if chosen == checked_device("auto", per_rank=True) else str(chosen)


# recipe keys the demo sets itself on the training stages' command lines, and from what
DEMO_KEYS = {
    "output_dir": "from --output",
    "device": "from --device",
    "data.dataset": "to its convert stage's dataset",
    "data.cache": "to its cache stage's latents",
    "policy.checkpoint": "to its policy stage's model",
    "validate.enabled": "to false: its validate stage validates both adapters",
}
OWN_KEYS = {
    "--policy-set": ("output_dir", "device", "data.dataset"),
    "--adapter-set": (
        "output_dir",
        "device",
        "data.cache",
        "policy.checkpoint",
        "validate.enabled",
    ),
}


def check_overrides(policy_set: list[str], adapter_set: list[str]) -> None:
    """Refuse an override of a key the demo sets itself: the run would train elsewhere or
    read other data than the demo's stages chain (or be overridden by the demo's own value)."""
    from frtc_train.recipe.overrides import parse_override

    for option, overrides in (("--policy-set", policy_set), ("--adapter-set", adapter_set)):
        for text in overrides:
            with _named(option):
                key = ".".join(parse_override(text)[0])
            if key in OWN_KEYS[option]:
                raise FrtcUserError(
                    f"{option} {text}: the demo sets {key} itself ({DEMO_KEYS[key]}): drop "
                    "it, or run the stage's command by hand (each stage prints it)"
                )


def _check_recipe(argv: list[str], option: str) -> None:
    """Load the recipe ``argv[0]`` with the stage's overrides now, so that a mistyped key or
    value of ``option`` is refused before any stage runs (not when its training stage starts,
    after recording and conversion)."""
    from frtc_train.recipe import load_recipe

    with _named(option):
        load_recipe(argv[0], argv[1:])


@contextlib.contextmanager
def _named(option: str) -> Iterator[None]:
    """A recipe error in the block as one line naming the demo option it came from."""
    from frtc_train.recipe.typed import RecipeError

    try:
        yield
    except RecipeError as err:
        raise FrtcUserError(f"{option}: {err}") from None


def _cpu_only(device: str) -> bool:
    """The trainer's own resolution of ``device`` (``auto``: CUDA when present) is the CPU."""
    from frtc_train.trainer.distributed import DistInfo, resolve_device

    return resolve_device(device, DistInfo()).type == "cpu"


def _flag(on: bool, flag: str) -> list[str]:
    return [flag] if on else []


def _show(program: str, argv: list[str]) -> str:
    return " ".join([program, *argv])


def _config(p: DemoPaths, argv: list[str]) -> dict[str, object]:
    """The command line with the demo folder written as ``$DEMO`` (moving it keeps reuse) and
    the shipped recipes' folder as ``$RECIPES`` (their settings are fingerprinted on their own:
    another checkout or install of the same frtc keeps reuse), without what does not change
    the result (``--workers N``, ``--overwrite``, and ``validate.env=NAME``: the training
    stages run with ``validate.enabled=false``)."""
    root, recipes, kept, skip = str(p.root), str(RECIPES), [], False
    for arg in argv:
        if skip or arg == "--overwrite" or arg.startswith("validate.env="):
            skip = False
            continue
        if arg == "--workers":
            skip = True
            continue
        kept.append(arg.replace(root, "$DEMO").replace(recipes, "$RECIPES"))
    return {"argv": kept}


def _recipe(name: str) -> Path:
    path = RECIPES / name
    if not path.is_file():
        raise FrtcUserError(
            f"recipe {path} not found: reinstall frtc (its recipes ship in frtc_train/recipes/)"
        )
    return path


def recipe_digest(path: Path) -> str:
    """sha256 of a recipe's settings: the parsed YAML as canonical JSON, so that comments,
    layout and key order do not make a finished training stage run again."""
    try:
        settings = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise FrtcUserError(f"recipe {path} is not valid YAML ({err})") from err
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()

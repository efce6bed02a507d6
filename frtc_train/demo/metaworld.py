"""The demo on MetaWorld (``python -m frtc_train.demo --env metaworld:push-v3 [--quick]``).

The same path as the built-in demo, with the scripted MetaWorld expert as the teleoperator::

    record-env (expert -> LeRobot dataset) -> policy -> misalignment -> cache -> adapter
    -> ablation -> validate --env

Layout of ``ROOT`` is :class:`frtc_train.demo.stages.DemoPaths`' (``dataset/`` is written by
``frtc-data record-env``; there is no ``recordings/``). Actions are relative end-effector moves,
so the policy models them as they are (``model.relative=false``) and the adapter rolls the hand
position forward by the committed moves (``delta`` on state dims 0..2, gain fitted).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from frtc_train.demo.sizes import toy_adapter, toy_policy
from frtc_train.demo.stage import Stage
from frtc_train.demo.stages import (
    ABLATION_LABEL,
    RECORD_SEED,
    DemoPaths,
    _config,
    _flag,
    _frtc_data,
    _frtc_train,
    _show,
    adapter_stage,
    cache_stage,
    check_overrides,
    policy_stage,
)

POLICY = [
    "data.cameras=[corner2]", "data.aux=[]", "model.relative=false", "train.steps=6000",
    "train.checkpoint_every=2000", "train.eval_every=2000",
]  # fmt: skip
ADAPTER = [
    "adapter.rollforward.mode=delta", "adapter.rollforward.gain=auto",
    "adapter.rollforward.state_dims=[0,1,2]", "adapter.rollforward.action_dims=[0,1,2]",
]  # fmt: skip


@dataclass(frozen=True)
class MetaWorldDemoSize:
    """One MetaWorld demo size (every field ends up on a stage's command line)."""

    name: str
    episodes: int  # expert episodes (record-env --episodes)
    image_size: tuple[int, int]  # corner2 frames H, W
    workers: int
    noise: float  # std of the noise on the expert's actions (more varied states)
    policy: list[str] = field(default_factory=list)
    adapter: list[str] = field(default_factory=list)
    validate: list[str] = field(default_factory=list)
    misalignment: list[str] = field(default_factory=list)
    videos: int = 0


# Sized from the measured budget (docs/metaworld.md; run end to end: 55 min on 2 cores): an
# episode that runs to the 400-step limit costs ~100 renders (policy + oracle, K = 8), 7-8 s at
# the idle-machine rates (60 ms/frame) and ~27 s per worker next to other jobs; about
# 35 min on 2 idle cores, 1-1.5 h on busy ones.
FULL = MetaWorldDemoSize(
    name="full", episodes=80, image_size=(64, 64), workers=2, noise=0.1,
    policy=["model.image_size=[64,64]", "train.steps=4000"],
    adapter=["train.steps=1000", "train.num_workers=0"],
    validate=["--delays", "4", "8", "--episodes", "10", "--execute", "8"],
    misalignment=["--delays", "8", "--episodes", "8", "--execute", "8"],
    videos=2,
)  # fmt: skip
QUICK = MetaWorldDemoSize(
    name="quick", episodes=4, image_size=(32, 32), workers=1, noise=0.1,
    policy=toy_policy(40),
    adapter=toy_adapter(20),
    validate=["--delays", "2", "4", "--episodes", "1", "--execute", "4", "--max-seconds", "0.2"],
    misalignment=[
        "--delays", "4", "--episodes", "1", "--execute", "4", "--max-seconds", "0.2",
    ],
    videos=1,
)  # fmt: skip
SIZES = {s.name: s for s in (FULL, QUICK)}


def build_metaworld_stages(
    size: MetaWorldDemoSize,
    root: Path,
    env: str,
    *,
    device: str = "auto",
    quiet: bool = False,
    policy_set: list[str] | None = None,
    adapter_set: list[str] | None = None,
) -> list[Stage]:
    """record-env -> policy -> misalignment -> cache -> adapter -> ablation -> validate.

    ``policy_set``/``adapter_set``: recipe overrides applied after the env's and the size's.
    """
    p = DemoPaths(root)
    check_overrides(policy_set or [], adapter_set or [])
    policy = [*POLICY, *size.policy, *(policy_set or [])]
    # validate.env: the run folders' recipe.yaml validates in the env, not the built-in scene
    # (the stages switch their own validation off: the validate stage runs both adapters)
    adapter = [*ADAPTER, f"validate.env={env}", *size.adapter, *(adapter_set or [])]
    return [
        _record(size, env, p, quiet),
        policy_stage(
            p,
            device,
            quiet,
            size.workers,
            policy,
            data_stage="record",
            title="train the demo policy on the expert episodes",
        ),
        _validate(size, env, p, quiet, misalignment=True),
        cache_stage(p, device, quiet, data_stage="record"),
        adapter_stage(p, device, quiet, size.workers, adapter),
        adapter_stage(p, device, quiet, size.workers, adapter, True),
        _validate(size, env, p, quiet),
    ]


def _record(size: MetaWorldDemoSize, env: str, p: DemoPaths, quiet: bool) -> Stage:
    argv = ["record-env", "--env", env, "--episodes", str(size.episodes)]
    argv += ["--output", str(p.dataset), "--size", *map(str, size.image_size)]
    argv += ["--seed", str(RECORD_SEED), "--noise", str(size.noise)]
    argv += ["--workers", str(size.workers), "--overwrite"]
    return Stage(
        name="record", title=f"record scripted {env} expert episodes as a LeRobot dataset",
        run=_frtc_data(lambda: argv + _flag(quiet, "--quiet")), command=_show("frtc-data", argv),
        config=_config(p, argv), outputs=(p.dataset / "meta" / "info.json", p.dataset),
        clean=(p.dataset,), requires=("frtc_data.cli.record_env", "metaworld"),
    )  # fmt: skip


def _validate(
    size: MetaWorldDemoSize, env: str, p: DemoPaths, quiet: bool, misalignment: bool = False
) -> Stage:
    """``validate --env`` with the adapters, or (``misalignment``) the frozen policy alone."""
    folder = p.misalignment if misalignment else p.validation
    argv = ["validate"] if misalignment else ["validate", str(p.adapter)]
    argv += ["--policy", str(p.policy / "model"), "--env", env]
    if misalignment:
        argv += ["--analysis", "misalignment", "--modes", "sync", *size.misalignment]
    else:
        argv += ["--compare", f"{ABLATION_LABEL}={p.ablation}", *size.validate]
        argv += ["--videos", str(size.videos)]
    argv += ["--output", str(folder), "--workers", str(size.workers)]
    return Stage(
        name="misalignment" if misalignment else "validate",
        title=f"{'misalignment analysis of the frozen policy' if misalignment else 'validate'} "
        f"in {env}",
        run=_frtc_train(lambda: argv + _flag(quiet, "--quiet")),
        command=_show("frtc-train", argv), config=_config(p, argv),
        outputs=(folder / "results.json", folder / "results.md"), clean=(folder,),
        upstream=("policy",) if misalignment else ("adapter", "ablation", "policy"),
        requires=("frtc_train.cli.validate", "frtc_data.envs"),
    )  # fmt: skip


def format_metaworld_summary(root: Path, stages: list[dict[str, object]]) -> str:
    """Stage times and the two tables (the built-in scene's claims are not checked here)."""
    p = DemoPaths(root)
    lines = ["", "== stages"]
    for s in stages:
        lines.append(f"  {s['name']:<12} {s['status']:<8} {s['seconds']:7.0f} s  {s['title']}")
    for title, folder in (("misalignment analysis", p.misalignment), ("validation", p.validation)):
        table = folder / "results.md"
        if table.is_file():
            lines += ["", f"== {title}", "", table.read_text().rstrip()]
    return "\n".join(lines)

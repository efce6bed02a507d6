"""The demo pipeline: stage reuse and invalidation (fast), and the quick demo end to end (slow)."""

from __future__ import annotations

import json
import shlex
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.demo.cli import main as demo_main
from frtc_train.demo.reuse import (
    fingerprint,
    finish_marker,
    marker_path,
    plan,
    read_marker,
    start_marker,
)
from frtc_train.demo.runner import StageFailedError, run_stages
from frtc_train.demo.sizes import FULL, QUICK
from frtc_train.demo.stage import Stage
from frtc_train.demo.stages import build_stages, recipe_digest
from frtc_train.demo.summary import headline
from tests.fixtures.demo_factory import quick_demo, run_quick_demo  # noqa: F401  (session fixture)


class Chain:
    """Three toy stages a -> b -> c that write files and count their executions."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.calls: list[str] = []
        self.fail: set[str] = set()
        self.settings = {"a": 1, "b": 1, "c": 1}

    def stages(self, resumable: bool = False) -> list[Stage]:
        return [
            self._stage(n, up, resumable) for n, up in (("a", ()), ("b", ("a",)), ("c", ("b",)))
        ]

    def _stage(self, name: str, upstream: tuple[str, ...], resumable: bool) -> Stage:
        return Stage(
            name=name, title=f"stage {name}", run=self._runner(name), command=f"make {name}",
            config={"setting": self.settings[name]}, outputs=(self.root / name / "out.txt",),
            clean=(self.root / name,), upstream=upstream, resumable=resumable,
        )  # fmt: skip

    def _runner(self, name: str):
        def run() -> int:
            self.calls.append(name)
            if name in self.fail:
                return 3
            folder = self.root / name
            folder.mkdir(parents=True, exist_ok=True)
            previous = (folder / "out.txt").read_text() if (folder / "out.txt").exists() else ""
            (folder / "out.txt").write_text(previous + f"{name}={self.settings[name]}\n")
            return 0

        return run

    def run(self, rerun: tuple[str, ...] = (), resumable: bool = False) -> list[str]:
        """Run the chain; the statuses in order."""
        results = run_stages(self.stages(resumable), self.root, rerun=rerun, out=_Sink())
        return [r.status for r in results]


class _Sink:
    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


def test_a_second_run_reuses_every_finished_stage(tmp_path: Path) -> None:
    chain = Chain(tmp_path)
    assert chain.run() == ["ran", "ran", "ran"]
    assert chain.run() == ["reused", "reused", "reused"]
    assert chain.calls == ["a", "b", "c"]
    marker = read_marker(tmp_path, "b")
    assert marker is not None and marker.status == "done"
    assert marker.upstream_runs == {"a": read_marker(tmp_path, "a").run_id}  # type: ignore[union-attr]


def test_a_changed_stage_reruns_itself_and_everything_downstream(tmp_path: Path) -> None:
    chain = Chain(tmp_path)
    chain.run()
    chain.settings["b"] = 2
    assert chain.run() == ["reused", "ran", "ran"]
    assert chain.calls == ["a", "b", "c", "b", "c"]
    # a fresh run cleans the stage's old output first
    assert (tmp_path / "b" / "out.txt").read_text() == "b=2\n"


def test_a_missing_output_or_a_rerun_request_invalidates_downstream(tmp_path: Path) -> None:
    chain = Chain(tmp_path)
    chain.run()
    (tmp_path / "a" / "out.txt").unlink()
    assert chain.run() == ["ran", "ran", "ran"]
    assert chain.run(rerun=("b",)) == ["reused", "ran", "ran"]


def test_an_upstream_rerun_with_the_same_settings_still_invalidates(tmp_path: Path) -> None:
    chain = Chain(tmp_path)
    chain.run()
    chain.run(rerun=("a",))
    decisions = plan(chain.stages(), tmp_path)
    assert [d.action for d in decisions] == ["reuse", "reuse", "reuse"]
    # a marker pointing at an older run of its upstream is stale
    path = marker_path(tmp_path, "a")
    data = json.loads(path.read_text())
    data["run_id"] = "another-run"
    path.write_text(json.dumps(data))
    assert [d.action for d in plan(chain.stages(), tmp_path)] == ["reuse", "run", "run"]
    assert "upstream stage 'a' changed" in plan(chain.stages(), tmp_path)[1].reason


def test_a_failed_stage_stops_the_pipeline_and_keeps_earlier_stages(tmp_path: Path) -> None:
    chain = Chain(tmp_path)
    chain.fail = {"b"}
    with pytest.raises(StageFailedError, match=r"stage 'b' \(stage b\) exited with status 3"):
        chain.run()
    assert chain.calls == ["a", "b"]
    chain.fail = set()
    assert chain.run() == ["reused", "ran", "ran"]


def test_an_interrupted_resumable_stage_continues_in_place(tmp_path: Path) -> None:
    chain = Chain(tmp_path)
    chain.fail = {"b"}
    with pytest.raises(StageFailedError):
        chain.run(resumable=True)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "out.txt").write_text("partial\n")
    chain.fail = set()
    assert chain.run(resumable=True) == ["reused", "resumed", "ran"]
    assert (tmp_path / "b" / "out.txt").read_text() == "partial\nb=1\n"  # not cleaned


def test_a_stage_whose_code_is_missing_stops_with_a_clear_message(tmp_path: Path) -> None:
    stage = Stage(
        name="validate", title="validate", run=lambda: 0, command="x", config={},
        outputs=(tmp_path / "v",), requires=("frtc_train.no_such_module",),
    )  # fmt: skip
    with pytest.raises(StageFailedError, match=r"module frtc_train\.no_such_module is missing"):
        run_stages([stage], tmp_path, out=_Sink())


def test_cleaning_refuses_paths_outside_the_demo_folder(tmp_path: Path) -> None:
    outside = tmp_path / "precious"
    outside.mkdir()
    stage = Stage(
        name="s", title="s", run=lambda: 0, command="x", config={}, outputs=(),
        clean=(outside,),
    )  # fmt: skip
    with pytest.raises(StageFailedError, match="refusing to delete"):
        run_stages([stage], tmp_path / "demo", out=_Sink())
    assert outside.is_dir()


def test_unknown_rerun_stage_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="unknown stage 'x'"):
        run_stages(Chain(tmp_path).stages(), tmp_path, rerun=("x",), out=_Sink())


def test_demo_stages_chain_the_public_verbs_and_survive_a_moved_folder(tmp_path: Path) -> None:
    stages = build_stages(QUICK, tmp_path / "one")
    by = {s.name: s for s in stages}
    assert list(by) == ["record", "convert", "policy", "misalignment", "cache", "adapter",
                        "ablation", "validate", "gap"]  # fmt: skip
    assert by["convert"].upstream == ("record",)
    assert set(by["validate"].upstream) == {"adapter", "ablation", "policy", "misalignment"}
    assert "loss.policy=0 loss.readout=0" in by["ablation"].command  # the paper's +OPM row
    assert "loss.policy=0" not in by["adapter"].command
    assert "--compare no_lpolicy=" in by["validate"].command
    # the gap analysis takes oracle's rows over from validate
    assert "--analysis gap" in by["gap"].command and "validate" in by["gap"].upstream
    assert by["policy"].command.startswith("frtc-train ")
    assert "demo_policy.yaml" in by["policy"].command
    assert by["cache"].command.startswith("frtc-data cache-latents ")
    # the misalignment table needs only the frozen policy: it runs before any adapter
    assert by["misalignment"].upstream == ("policy",)
    assert "--analysis misalignment" in by["misalignment"].command
    # the default scene is push-slide: its preset and operator, relative policy actions, delta
    # roll-forward
    assert "--scene push-slide" in by["record"].command
    assert "--operator steady" in by["record"].command
    assert "--preset frtc-sim-slide" in by["convert"].command
    assert "model.relative=false" in by["policy"].command
    assert "adapter.rollforward.mode=delta" in by["adapter"].command
    push = {s.name: s for s in build_stages(QUICK, tmp_path / "push", scene="push")}
    assert "--preset frtc-sim " in push["convert"].command
    assert "rollforward" not in push["adapter"].command
    moved = build_stages(replace(QUICK, workers=3), tmp_path / "two", quiet=True)
    for a, b in zip(stages, moved, strict=True):
        assert fingerprint(a.name, a.config) == fingerprint(b.name, b.config)
    assert "recipe_settings" in by["policy"].config and "recipe_settings" in by["adapter"].config


def test_another_checkout_of_the_same_recipes_keeps_reuse(tmp_path: Path, monkeypatch) -> None:
    from frtc_train.demo import stages as demo_stages

    here = {s.name: s for s in build_stages(QUICK, tmp_path / "demo")}
    copy = tmp_path / "other_checkout" / "recipes"
    shutil.copytree(demo_stages.RECIPES, copy)
    monkeypatch.setattr(demo_stages, "RECIPES", copy)
    there = {s.name: s for s in build_stages(QUICK, tmp_path / "demo")}
    assert str(copy) in there["policy"].command  # it runs the other checkout's recipe
    for name in ("policy", "adapter", "ablation"):
        assert fingerprint(name, here[name].config) == fingerprint(name, there[name].config)
    (copy / "demo_policy.yaml").write_text(
        (copy / "demo_policy.yaml").read_text().replace("chunk_size: 16", "chunk_size: 12")
    )
    edited = {s.name: s for s in build_stages(QUICK, tmp_path / "demo")}
    assert fingerprint("policy", edited["policy"].config) != fingerprint(
        "policy", here["policy"].config
    )


def test_the_push_relative_demo_keeps_the_human_operator(tmp_path: Path) -> None:
    scene = "push-relative"
    relative = {s.name: s for s in build_stages(QUICK, tmp_path / "relative", scene=scene)}
    assert "--scene push-relative" in relative["record"].command
    assert "--operator" not in relative["record"].command  # the human-like one records it
    assert "--preset frtc-sim-relative" in relative["convert"].command
    assert "model.relative=false" in relative["policy"].command
    assert "adapter.rollforward.mode=delta" in relative["adapter"].command


def test_a_recipe_edit_retrains_only_when_a_setting_changes(tmp_path: Path) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text("kind: policy\ntrain:\n  steps: 10  # ten\n  batch_size: 4\n")
    digest = recipe_digest(recipe)
    recipe.write_text("# a new comment\nkind: policy\ntrain: {batch_size: 4, steps: 10}\n")
    assert recipe_digest(recipe) == digest  # comments, layout and key order do not count
    recipe.write_text("kind: policy\ntrain:\n  steps: 11\n  batch_size: 4\n")
    assert recipe_digest(recipe) != digest
    recipe.write_text("kind: [policy\n")
    with pytest.raises(FrtcUserError, match="not valid YAML"):
        recipe_digest(recipe)


@pytest.mark.parametrize("size", [QUICK, FULL], ids=["quick", "full"])
def test_every_stage_command_is_accepted_by_its_cli(size, tmp_path: Path, capsys) -> None:
    """The stage command lines parse with the real verbs; the recipe overrides resolve."""
    from frtc_data.cli.main import VERBS as DATA_VERBS
    from frtc_data.cli.runner import build_parser
    from frtc_train.cli.main import VERBS as TRAIN_VERBS
    from frtc_train.cli.main import main as frtc_train

    parsers = {
        "frtc-data": build_parser("frtc-data", "", DATA_VERBS),
        "frtc-train": build_parser("frtc-train", "", TRAIN_VERBS),
    }
    for stage in build_stages(size, tmp_path):
        program, *argv = shlex.split(stage.command)
        if stage.name in ("policy", "adapter", "ablation"):  # the trainer checks the recipe
            assert frtc_train([*argv, "--dry-run"]) == 0, stage.command
        else:
            parsers[program].parse_args(argv)
    assert "output_dir:" in capsys.readouterr().out


def test_headline_reports_the_key_modes_at_the_largest_delay() -> None:
    rows = [
        {"mode": "sync", "delay": 2, "success_rate": 1.0, "episodes": 4},
        {"mode": "sync", "delay": 8, "success_rate": 0.75, "episodes": 4},
        {"mode": "futurertc", "delay": 8, "success_rate": 0.5, "episodes": 4},
        {"mode": "te", "delay": 8, "success_rate": 0.25, "episodes": 4},
    ]
    assert headline({"rows": rows}) == "success at d = 8 over 4 episodes: sync 75 %, futurertc 50 %"


def test_validate_stage_asks_for_videos_and_the_summary_lists_them(tmp_path: Path) -> None:
    from frtc_train.demo.summary import format_summary

    validate = {s.name: s for s in build_stages(QUICK, tmp_path)}["validate"]
    assert "--videos 1" in validate.command
    assert "--videos 3" in {s.name: s for s in build_stages(FULL, tmp_path)}["validate"].command
    (tmp_path / "validation" / "videos").mkdir(parents=True)
    results = {"rows": [], "videos": ["videos/state_0_d4.mp4"]}
    (tmp_path / "validation" / "results.json").write_text(json.dumps(results))
    (tmp_path / "validation" / "videos" / "state_0_d4.mp4").write_bytes(b"mp4")
    text = format_summary(tmp_path, {"stages": [], "total_seconds": 0.0, "plots": []})
    assert f"  {tmp_path / 'validation' / 'videos' / 'state_0_d4.mp4'}" in text.splitlines()


def test_plan_option_lists_the_stages_without_running(tmp_path: Path, capsys) -> None:
    assert demo_main(["--quick", "--output", str(tmp_path / "d"), "--plan"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "[1/9] record: run (not run yet)" and len(lines) == 9
    assert not (tmp_path / "d").exists()


def test_a_folder_holding_the_other_size_is_refused(tmp_path: Path, capsys) -> None:
    (tmp_path / "stages").mkdir()
    (tmp_path / "stages" / "size").write_text("full\n")
    assert demo_main(["--quick", "--output", str(tmp_path)]) == 2
    assert "holds the 'full' demo" in capsys.readouterr().err


def test_plan_says_a_folder_of_another_scene_would_be_refused(tmp_path: Path, capsys) -> None:
    """A folder from before the default changed: the plan says what a run would, not 'run'."""
    (tmp_path / "stages").mkdir()
    (tmp_path / "stages" / "size").write_text("full push-relative\n")
    assert demo_main(["--output", str(tmp_path), "--plan"]) == 2
    captured = capsys.readouterr()
    assert "holds the 'full push-relative' demo" in captured.err and captured.out == ""
    assert demo_main(["--output", str(tmp_path), "--plan", "--scene", "push-relative"]) == 0
    assert (tmp_path / "stages" / "size").read_text() == "full push-relative\n"


@pytest.mark.slow
def test_quick_demo_runs_end_to_end_and_reuses_its_stages(quick_demo, capsys) -> None:  # noqa: F811
    root, first = quick_demo
    assert [s["name"] for s in first["stages"]] == [
        "record", "convert", "policy", "misalignment", "cache", "adapter", "ablation", "validate",
        "gap",
    ]  # fmt: skip
    assert all(s["status"] in ("ran", "reused") for s in first["stages"])
    results = json.loads((root / "validation" / "results.json").read_text())
    modes = {r["mode"] for r in results["rows"]}
    assert {"sync", "naive_async", "futurertc", "futurertc[no_lpolicy]", "oracle"} <= modes
    assert {int(r["delay"]) for r in results["rows"]} == {2, 4}
    assert results["settings"]["scene"] == "push-slide"  # the default scene, from the policy
    regime = json.loads((root / "misalignment" / "results.json").read_text())
    assert {r["mode"] for r in regime["rows"]} >= {"sync", "stale_obs/true_state/A[0:K]"}
    assert regime["settings"]["adapter_dir"] is None  # before any adapter
    assert all(Path(p).stat().st_size > 0 for p in first["plots"]) and len(first["plots"]) == 2
    capsys.readouterr()
    again = run_quick_demo(root)
    assert [s["status"] for s in again["stages"]] == ["reused"] * 9
    printed = capsys.readouterr().out
    assert "| futurertc |" in printed and "kinematics.png" in printed
    assert "] held-out: the adapter's latent nearer" in printed  # from adapter/eval.jsonl
    assert "success at d = 4" in printed
    assert "== Where `futurertc`'s gap to `oracle` comes from at d = 4" in printed
    assert "| futurertc/true_wrist |" in printed


@pytest.mark.integration
def test_trainer_stages_use_one_single_threaded_rank_per_worker_on_a_cpu(tmp_path: Path) -> None:
    from frtc_train.demo.stages import _trainer
    from tests.fixtures.latent_cache_factory import write_latent_cache

    cams = {"observation.images.front": ((2, 3), 8, "float16")}
    cache = write_latent_cache(tmp_path / "cache", [12, 10, 9, 11], cameras=cams, values="random")
    out = tmp_path / "run"
    recipe = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"
    argv = [str(recipe), f"data.cache={cache}", f"output_dir={out}", "train.steps=2"]
    assert _trainer(lambda: argv, 2, "cpu")() == 0
    state = json.loads(next((out / "checkpoints").glob("step_*/trainer_state.json")).read_text())
    assert state["world_size"] == 2
    assert (out / "model" / "adapter_config.json").is_file()


def _row(
    mode: str, success: float, accel: float | None = None, delay: int = 8, time: float = 5.0
) -> dict:
    return {
        "mode": mode, "delay": delay, "success_rate": success, "acceleration_boundary": accel,
        "time_to_success_s": time,
    }  # fmt: skip


def test_target_checks_read_the_largest_delay() -> None:
    from frtc_train.demo.targets import check_targets, format_checks

    rows = [
        _row("sync", 0.5, delay=2), _row("sync", 0.94, 50.0, time=6.0),
        _row("naive_async", 0.60, 400.0), _row("stale", 0.70, 250.0),
        _row("scm", 0.78, 150.0), _row("futurertc[no_lpolicy]", 0.84, 120.0),
        _row("futurertc", 0.90, 100.0, time=4.0), _row("oracle", 0.92, 110.0),
        _row("rtc", 0.5, 90.0),
    ]  # fmt: skip
    checks = check_targets(rows)
    assert [c.holds for c in checks] == [True, True, True, True, False, None, True, True]
    assert "rtc 90, futurertc 100" in checks[4].figures  # rtc is smoother here
    assert "best alternative scm 78 %" in checks[6].figures
    assert "sync 6.00 s vs 4.00 s" in checks[7].figures
    rows[1]["success_rate"] = 0.79  # sync below 90 % and naive no longer 20 points below
    rows[4]["success_rate"] = 0.95  # scm above +OPM breaks the ablation order and beats ours
    held = [c.holds for c in check_targets(rows)]
    assert held[:2] == [False, False] and held[3] is False and held[6] is False
    text = format_checks(check_targets([r for r in rows if r["mode"] != "oracle"]))
    assert "[missing] futurertc within 5 points of oracle" in text


def test_the_guided_adapter_must_be_smoothest_and_keep_futurertcs_success() -> None:
    from frtc_train.demo.targets import check_targets

    rows = [_row("futurertc", 0.90, 100.0), _row("rtc", 0.5, 90.0),
            _row("futurertc_rtc", 0.88, 60.0)]  # fmt: skip

    def guided(rows: list[dict]):
        return next(c for c in check_targets(rows) if c.claim.startswith("futurertc_rtc"))

    check = guided(rows)
    assert check.holds is True
    assert "futurertc_rtc 60, rtc 90, futurertc 100" in check.figures
    assert "success futurertc_rtc 88 %, futurertc 90 %" in check.figures
    rows[2]["success_rate"] = 0.84  # smoother, but 6 points of futurertc's success lost
    assert guided(rows).holds is False
    rows[2].update(success_rate=0.95, acceleration_boundary=95.0)  # rtc is smoother
    assert guided(rows).holds is False
    assert guided(rows[:2]).holds is None


def test_regime_checks_read_the_misalignment_table() -> None:
    from frtc_train.demo.targets import misalignment_checks

    table = {  # mode -> success at d = 2, 8: the paper's pattern
        "sync": (0.96, 0.94),
        "stale_obs/stale_state/A[0:K]": (0.90, 0.30),
        "stale_obs/stale_state/A[d:d+K]": (0.92, 0.70),
        "stale_obs/true_state/A[0:K]": (0.90, 0.35),
        "true_obs/true_state/A[0:K]": (0.96, 0.96),
    }
    rows = [
        _row(m, s, delay=d) for m, pair in table.items() for d, s in zip((2, 8), pair, strict=True)
    ]
    checks = misalignment_checks(rows)
    assert [c.holds for c in checks] == [True, True, True, True]
    assert "d=2 90 %" in checks[0].figures and "largest gap 2 points" in checks[2].figures
    rows = [r for r in rows if not (r["mode"].startswith("stale_obs/true") and r["delay"] == 8)]
    rows.append(_row("stale_obs/true_state/A[0:K]", 0.90, delay=8))  # a stale image is harmless
    assert misalignment_checks(rows)[3].holds is False
    assert misalignment_checks([_row("sync", 0.9)]) == []  # the analysis did not run


def test_time_to_success_is_compared_on_the_states_both_modes_solve() -> None:
    from frtc_train.demo.targets import check_targets

    rows = [_row("futurertc", 0.9, time=4.0), _row("naive_async", 0.1, time=2.0),
            _row("sync", 0.9, time=5.0)]  # fmt: skip
    for row in rows:
        row["steps_to_success"] = row["time_to_success_s"] * 30
    # naive_async solves only state 0, the easy one, fast; futurertc solves it faster
    episodes = [
        {"mode": "futurertc", "delay": 8, "index": 0, "success": True, "success_step": 45},
        {"mode": "futurertc", "delay": 8, "index": 1, "success": True, "success_step": 195},
        {"mode": "naive_async", "delay": 8, "index": 0, "success": True, "success_step": 60},
        {"mode": "naive_async", "delay": 8, "index": 1, "success": False, "success_step": None},
        {"mode": "sync", "delay": 8, "index": 1, "success": True, "success_step": 210},
    ]
    fastest = check_targets(rows, episodes)[-1]
    assert fastest.holds is True
    assert (
        "naive_async 2.00 s vs 1.50 s on 1 shared (futurertc sooner on 1, later on 0, sign "
        "test p = 1.00)" in fastest.figures
    )
    assert check_targets(rows)[-1].holds is False  # unpaired means favour the easy state


def test_time_to_success_carries_the_sign_test_over_the_shared_states() -> None:
    from frtc_train.demo.targets import check_targets

    rows = [_row("futurertc", 1.0, time=3.0), _row("rtc", 1.0, time=3.3)]
    for row in rows:
        row["steps_to_success"] = row["time_to_success_s"] * 30
    episodes = [  # futurertc is sooner on 9 of 10 shared states, later on none, one tie
        {"mode": mode, "delay": 8, "index": i, "success": True, "success_step": step}
        for i in range(10)
        for mode, step in (("futurertc", 90), ("rtc", 90 if i == 0 else 99))
    ]
    fastest = check_targets(rows, episodes)[-1]
    assert fastest.holds is True
    assert (
        "rtc 3.27 s vs 3.00 s on 10 shared (futurertc sooner on 9, later on 0, sign test "
        "p = 0.0039)" in fastest.figures
    )


def test_the_ablation_carries_each_steps_time_to_success_without_changing_its_verdict() -> None:
    from frtc_train.demo.targets import check_targets

    rows = [_row("stale", 0.5), _row("scm", 0.6), _row("futurertc[no_lpolicy]", 0.94),
            _row("futurertc", 0.91)]  # fmt: skip
    for row in rows:
        row["steps_to_success"] = row["time_to_success_s"] * 30
    steps = {"stale": 210, "scm": 180, "futurertc[no_lpolicy]": 120, "futurertc": 90}
    episodes = [  # every mode solves states 0-3; +L_policy is sooner on all four, ties on none
        {"mode": m, "delay": 8, "index": i, "success": True, "success_step": step + i}
        for m, step in steps.items() for i in range(4)
    ]  # fmt: skip
    ablation = next(c for c in check_targets(rows, episodes) if c.claim.startswith("ablation"))
    assert ablation.holds is False  # the order is in success: +L_policy 91 < +OPM 94
    assert (
        "futurertc 3.05 s vs futurertc[no_lpolicy] 4.05 s on 4 shared (futurertc sooner on 4, "
        "later on 0, sign test p = 0.12)" in ablation.figures
    )
    assert "scm 6.05 s vs stale 7.05 s" in ablation.figures
    without = next(c for c in check_targets(rows) if c.claim.startswith("ablation"))
    assert "time to success" not in without.figures  # no episodes: no paired times


def test_claims_comparing_two_modes_carry_the_paired_comparison() -> None:
    from frtc_train.demo.targets import check_targets, misalignment_checks

    wins = {  # 10 shared initial states at d = 8
        "futurertc": [1] * 9 + [0],
        "oracle": [1] * 10,
        "stale": [0] * 5 + [1] * 5,
        "scm": [0] * 4 + [1] * 6,
        "futurertc[no_lpolicy]": [1] * 8 + [0] * 2,
    }
    rows = [_row(m, sum(w) / 10) for m, w in wins.items()]
    episodes = [
        {"mode": m, "delay": 8, "index": i, "success": bool(s), "success_step": 90 if s else None}
        for m, w in wins.items() for i, s in enumerate(w)
    ]  # fmt: skip
    checks = {c.claim: c for c in check_targets(rows, episodes)}
    oracle = checks["futurertc within 5 points of oracle"]
    assert oracle.holds is False  # 10 points below
    assert "paired futurertc - oracle: -10 points on 10 shared states (0 vs 1 discordant" in (
        oracle.figures
    )
    best = checks["futurertc >= 10 points above the best alternative"]
    assert "paired futurertc - scm: +30 points on 10 shared states (4 vs 1 discordant" in (
        best.figures
    )
    ablation = next(c for c in checks.values() if c.claim.startswith("ablation"))
    assert "paired scm - stale: +10 points" in ablation.figures
    assert "paired futurertc - futurertc[no_lpolicy]: +10 points" in ablation.figures
    assert "paired" not in check_targets(rows)[2].figures  # no episodes: the rates only
    mis = [_row("stale_obs/stale_state/A[0:K]", 0.5, delay=d) for d in (2, 8)]
    mis.append(_row("stale_obs/stale_state/A[d:d+K]", 0.2))
    mis_episodes = [
        {"mode": r["mode"], "delay": 8, "index": i, "success": i < 10 * r["success_rate"]}
        for r in mis[1:] for i in range(10)
    ]  # fmt: skip
    regime = misalignment_checks(mis, mis_episodes)[1]
    assert regime.holds is False
    assert "paired: -30 points on 10 shared states (0 vs 3 discordant, p = 0.25)" in regime.figures


def test_the_true_pair_is_held_against_delay_free_sync_when_it_ran() -> None:
    from frtc_train.demo.targets import misalignment_checks

    rows = [
        _row("stale_obs/stale_state/A[0:K]", s, delay=d) for d, s in ((2, 0.9), (8, 0.5))
    ] + [
        _row("sync", 0.80, delay=2), _row("sync", 0.80, delay=8),  # stalls brake the arm
        _row("true_obs/true_state/A[0:K]", 0.90, delay=2),
        _row("true_obs/true_state/A[0:K]", 0.92, delay=8),
    ]  # fmt: skip
    stalled = misalignment_checks(rows)[2]
    assert stalled.holds is False and "largest gap 12 points" in stalled.figures
    free = misalignment_checks([*rows, _row("sync", 0.88, delay=0)])[2]
    assert free.holds is True
    assert free.claim.endswith("within 5 points of delay-free sync (d=0) at every delay")
    assert "largest gap 4 points (delay-free sync 88 %)" in free.figures


def test_policy_and_adapter_overrides_reach_their_stages_and_change_their_fingerprint(
    tmp_path: Path, capsys
) -> None:
    """--policy-set/--adapter-set append recipe overrides after the size's and the scene's; a
    finished policy stage with other overrides runs again."""
    plain = {s.name: s for s in build_stages(QUICK, tmp_path)}
    tuned = {
        s.name: s
        for s in build_stages(
            QUICK, tmp_path, policy_set=["train.steps=90"], adapter_set=["loss.obs=2"]
        )
    }
    assert tuned["policy"].command.endswith(" train.steps=90")
    assert tuned["policy"].command.index("train.steps=80") < tuned["policy"].command.index(
        "train.steps=90"
    )  # the later override wins
    assert "loss.obs=2" in tuned["adapter"].command
    assert "loss.obs=2" in tuned["ablation"].command
    assert tuned["record"].config == plain["record"].config
    finish_marker(tmp_path, start_marker(tmp_path, plain["policy"], {}))
    decisions = {d.stage: d for d in plan(list(tuned.values()), tmp_path)}
    assert decisions["policy"].reason == "its settings changed"
    argv = ["--quick", "--output", str(tmp_path), "--policy-set", "train.steps=90", "--plan"]
    (tmp_path / "stages" / "size").write_text("quick push-slide\n")  # the default scene's
    assert demo_main(argv) == 0
    assert "[3/9] policy: run (its settings changed)" in capsys.readouterr().out


def _catches(pid: int, signum: int) -> bool:
    """Process ``pid`` has a handler for ``signum`` (``SigCgt`` of its ``/proc`` status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    status = Path(f"/proc/{pid}/status")
    try:
        return "State:\tZ" not in status.read_text()
    except FileNotFoundError:
        return False


@pytest.mark.parametrize(
    ("signum", "handler"),
    [("SIGINT", "signal.default_int_handler"), ("SIGTERM", "signal.SIG_DFL")],
)
def test_an_interrupted_trainer_launch_ends_every_process_it_started(
    tmp_path: Path, signum: str, handler: str
) -> None:
    """Ctrl-C (or ``kill``: SIGTERM) while torchrun trains must stop its ranks too, not only
    torchrun: its group is in a session of its own, so the ranks would train on, unseen, and
    hold the trainer's lock against the next run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    pid_file = tmp_path / "grandchild"
    launcher = (
        "import subprocess, sys, time\n"
        "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'])\n"
        f"open({str(pid_file)!r}, 'w').write(str(p.pid))\n"
        "time.sleep(120)\n"
    )
    driver = (  # the signal as in a terminal: a background job (CI) inherits SIGINT ignored
        "import os, signal, sys\n"
        f"signal.signal(signal.{signum}, {handler})\n"
        "from frtc_train.demo.stages import run_process_group\n"
        f"run_process_group([sys.executable, '-c', {launcher!r}], dict(os.environ))\n"
    )
    root = Path(__file__).resolve().parents[3]
    proc = subprocess.Popen([sys.executable, "-c", driver], cwd=root)
    deadline = time.monotonic() + 60
    while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.1)
    grandchild = int(pid_file.read_text())
    assert _alive(grandchild)
    # SIGTERM once run_process_group turns it into an interruption (it starts the group
    # first: a driver descheduled between the two would die by SIGTERM, its group left over)
    deadline = time.monotonic() + 60
    while not _catches(proc.pid, getattr(signal, signum)) and time.monotonic() < deadline:
        time.sleep(0.1)
    os.kill(proc.pid, getattr(signal, signum))
    assert proc.wait(timeout=60) != 0
    deadline = time.monotonic() + 10
    while _alive(grandchild) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(grandchild)

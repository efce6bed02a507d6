"""``frtc-train validate``: every output written, the misalignment analysis, user errors."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from frtc_train.cli.main import main
from tests.fixtures.validation_factory import write_models

FAST = ["--episodes", "1", "--max-seconds", "0.6", "--execute", "4", "--quiet"]


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return write_models(tmp_path_factory.mktemp("models"))


@pytest.fixture(scope="module")
def other_policy(tmp_path_factory):
    """A second toy policy (other weights) for the same scene and adapter."""
    from frtc_train.policies.demo_policy.model import save_demo_policy
    from tests.fixtures.validation_factory import tiny_policy_net

    return save_demo_policy(tiny_policy_net(seed=1), tmp_path_factory.mktemp("other") / "policy")


# what the recipe tests validate, and the rows each toy policy gives there
RECIPE_RUN = ["--delays", "2", "--modes", "stale", "futurertc"]


@pytest.fixture(scope="module")
def rows_by_policy(models, other_policy, tmp_path_factory):
    """``{policy folder: results.json rows}`` of ``RECIPE_RUN`` with ``--policy`` given."""
    policy, adapter = models
    out, rows = tmp_path_factory.mktemp("by_policy"), {}
    for name, folder in (("policy", policy), ("other", other_policy)):
        argv = [str(adapter), "--policy", str(folder), *RECIPE_RUN, "--output", str(out / name)]
        assert _validate(*argv, *FAST) == 0
        rows[folder] = json.loads((out / name / "results.json").read_text())["rows"]
    assert rows[policy] != rows[other_policy]  # the rows tell the two policies apart
    return rows


def _validate(*argv: str) -> int:
    return main(["validate", *argv])


def test_validate_writes_json_csv_markdown_and_plots(models, tmp_path, capsys):
    policy, adapter = models
    out = tmp_path / "out"
    modes = ["sync", "naive_async", "futurertc", "oracle", "te", "rtc", "futurertc_rtc"]
    status = _validate(
        str(adapter), "--policy", str(policy), "--delays", "1", "3", "--modes", *modes,
        "--output", str(out), *FAST,
    )  # fmt: skip
    assert status == 0
    results = json.loads((out / "results.json").read_text())
    assert [(r["mode"], r["delay"]) for r in results["rows"]] == [
        (m, d) for m in modes for d in (1, 3)
    ]
    assert len(results["episodes"]) == 14
    assert results["settings"]["image_size"] == [32, 32]  # the policy's training frames
    assert results["settings"]["task"] == "push the red puck onto the green disc"  # the scene's
    sync = next(r for r in results["rows"] if r["mode"] == "sync" and r["delay"] == 3)
    assert sync["mean_stall_steps"] > 0
    futurertc = next(r for r in results["rows"] if r["mode"] == "futurertc")
    assert futurertc["latent_error"] is not None and futurertc["state_error"] is not None
    assert futurertc["stale_latent_error"] > 0 and futurertc["stale_state_error"] > 0
    with (out / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 14 and rows[0]["mode"] == "sync" and "velocity_boundary" in rows[0]
    assert "stale_latent_error" in rows[0]
    table = (out / "results.md").read_text()
    assert "| futurertc |" in table and "d=3" in table
    largest = next(r for r in results["rows"] if r["mode"] == "futurertc" and r["delay"] == 3)
    stale = f"{largest['stale_latent_error']:.3g}"  # the details table is at the largest d
    assert "(stale frame's)" in table and f"({stale})" in table  # next to the prediction's
    for name in ("success_vs_delay.png", "kinematics.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| oracle |" in capsys.readouterr().out


def test_same_seed_gives_the_same_results(models, tmp_path):
    policy, adapter = models
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        args = ["--policy", str(policy), "--delays", "2", "--modes", "stale", "rtc"]
        assert _validate(str(adapter), *args, "--output", str(out), *FAST) == 0
        outs.append(json.loads((out / "results.json").read_text()))
    assert outs[0]["rows"] == outs[1]["rows"]


def test_misalignment_analysis_runs_the_eight_pairs(models, tmp_path):
    policy, adapter = models
    out = tmp_path / "mis"
    status = _validate(
        str(adapter), "--policy", str(policy), "--delays", "2", "--analysis", "misalignment",
        "--output", str(out), "--no-errors", *FAST,
    )  # fmt: skip
    assert status == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    names = {r["mode"] for r in rows}
    assert len(rows) == 9 and "true_obs/stale_state/A[d:d+K]" in names
    reference = rows[0]  # the delay-free reference comes with the analysis
    assert (reference["mode"], reference["delay"], reference["mean_stall_steps"]) == ("sync", 0, 0)
    assert "Misalignment analysis" in (out / "results.md").read_text()


def test_delay_free_reference_runs_sync_at_d0_on_the_same_states(models, tmp_path):
    policy, adapter = models
    argv = [str(adapter), "--policy", str(policy), *FAST, "--modes", "stale", "--delays", "2"]
    assert _validate(*argv, "--delay-free", "2", "--output", str(tmp_path / "free")) == 0
    results = json.loads((tmp_path / "free" / "results.json").read_text())
    assert [(r["mode"], r["delay"], r["episodes"]) for r in results["rows"]] == [
        ("sync", 0, 2), ("stale", 2, 1),
    ]  # fmt: skip
    free = [e for e in results["episodes"] if e["mode"] == "sync"]
    assert [e["index"] for e in free] == [0, 1] and all(e["stall_steps"] == 0 for e in free)
    table = (tmp_path / "free" / "results.md").read_text()
    assert "(sync at d=0, the delay-free reference: 2)" in table and "| d=0 | d=2 |" in table
    assert _validate(*argv, "--output", str(tmp_path / "none")) == 0  # off outside the analysis
    rows = json.loads((tmp_path / "none" / "results.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["stale"]
    assert _validate(*argv, "--delay-free", "-1", "--output", str(tmp_path / "bad")) == 2


def test_policy_comes_from_the_runs_recipe_and_output_defaults_next_to_it(
    models, other_policy, rows_by_policy, tmp_path
):
    policy, adapter = models
    run = adapter.parent
    recipe = {"kind": "adapter", "policy": {"backend": "demo", "checkpoint": str(other_policy)}}
    (run / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    try:
        assert _validate(str(run), *RECIPE_RUN, *FAST) == 0
        results = json.loads((run / "validation" / "results.json").read_text())
        # --policy overrides the recipe's policy
        out = tmp_path / "override"
        assert _validate(str(run), "--policy", str(policy), *RECIPE_RUN, "--output", str(out),
                         *FAST) == 0  # fmt: skip
        overridden = json.loads((out / "results.json").read_text())
    finally:
        (run / "recipe.yaml").unlink()
        shutil.rmtree(run / "validation", ignore_errors=True)
    assert results["settings"]["policy_dir"] == str(other_policy)
    assert results["settings"]["policy_backend"] == "demo"
    assert results["settings"]["adapter_dir"] == str(adapter)
    assert results["rows"] == rows_by_policy[other_policy]  # that policy ran, not the other
    assert overridden["settings"]["policy_dir"] == str(policy)
    assert overridden["rows"] == rows_by_policy[policy]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--delays", "6"], "delay 6 is outside 0..K=4"),
        (["--modes", "futurrtc"], "did you mean 'futurertc'"),
        (["--delays", "1", "--policy", "/nonexistent/policy"], "does not exist"),
        (["--delays", "1", "2", "--episodes", "1", "2", "3"], "one count >= 1 for each of the 2"),
        (["--delays", "2", "--modes", "futurertc/true_top"], "its cameras are scene, wrist"),
        (["--delays", "2", "--modes", "futurertc/true_robot_top"], "no camera 'top'"),
        (["--delays", "2", "--modes", "futurertc/true_stat"], "'futurertc/true_state'"),
        # a repeated delay or mode would pool the same episodes twice into one cell
        (["--delays", "2", "2", "--modes", "stale"], "--delays: delay 2 is given twice"),
        (["--delays", "2", "--modes", "stale", "sync", "stale"], "mode stale is given twice"),
        (["--delays", "2", "--episodes", "0"], "--episodes must be >= 1 per mode and delay"),
        (["--delays", "2", "--max-seconds", "0"], "--max-seconds must be a positive number"),
        (["--delays", "2", "--max-seconds", "inf"], "--max-seconds must be a positive number"),
        (["--delays", "2", "--steps", "0"], "--steps must be >= 1 Euler step"),
        (["--delays", "2", "--rtc-beta", "-1"], "--rtc-beta must be a number >= 0"),
        (["--delays", "2", "--te-decay", "nan"], "--te-decay must be a finite number"),
        # the validated mode is named, not the runtime mode that serves it
        (
            ["--execute", "10", "--delays", "4", "--modes", "te"],
            "mode te executes A[4:14] at d = 4",
        ),
        (["--execute", "13", "--delays", "0", "--modes", "sync"], "mode sync executes A[0:13]"),
        # a compared adapter's mode without its --compare says which option is missing
        (["--delays", "2", "--modes", "futurertc[nolp]"], "pass --compare nolp=DIR"),
    ],
)
def test_user_errors_are_one_line_with_exit_2(models, tmp_path, capsys, extra, message):
    policy, adapter = models
    out = tmp_path / "out"
    argv = [str(adapter), "--policy", str(policy), *FAST, "--output", str(out), *extra]
    assert _validate(*argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()  # nothing half-written


@pytest.mark.parametrize("where", ["file", "under_file", "blocked"])
def test_an_output_that_cannot_be_written_is_refused_before_any_episode(
    models, tmp_path, capsys, where
):
    policy, adapter = models
    file = tmp_path / "taken"
    file.write_text("someone's notes\n")
    out = {"file": file, "under_file": file / "out", "blocked": tmp_path / "out"}[where]
    if where == "blocked":  # a folder where results.json goes
        (out / "results.json").mkdir(parents=True)
    argv = [str(adapter), "--policy", str(policy), "--delays", "1", "--modes", "stale"]
    assert _validate(*argv, *FAST, "--output", str(out)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--output {out}" in err
    assert "validate:" not in err  # no episode ran (their progress lines)
    assert file.read_text() == "someone's notes\n"


def test_an_existing_output_keeps_other_files_and_drops_earlier_videos(models, tmp_path):
    """Another file stays; a video of an earlier validation that this one does not make goes
    (results.json lists this run's videos only)."""
    policy, adapter = models
    out = tmp_path / "out"
    (out / "videos").mkdir(parents=True)
    (out / "notes.txt").write_text("keep me\n")
    (out / "videos" / "state_4_d8.mp4").write_bytes(b"an earlier run's video")
    (out / "videos" / "mine.mp4").write_bytes(b"the user's")
    argv = [str(adapter), "--policy", str(policy), "--delays", "1", "--modes", "stale"]
    assert _validate(*argv, *FAST, "--output", str(out)) == 0
    assert (out / "notes.txt").read_text() == "keep me\n"
    assert not (out / "videos" / "state_4_d8.mp4").exists()
    assert (out / "videos" / "mine.mp4").exists()
    assert json.loads((out / "results.json").read_text())["videos"] == []


def test_compare_errors_name_the_compared_adapter(models, tmp_path, capsys):
    from tests.fixtures.validation_factory import identity_adapter

    policy, adapter = models
    short = identity_adapter(d_max=2).save_pretrained(tmp_path / "short" / "model")
    argv = [str(adapter), "--policy", str(policy), "--delays", "3", "--modes", "stale", *FAST,
            "--output", str(tmp_path / "out")]  # fmt: skip
    none = tmp_path / "none"
    cases = [
        (["--compare", f"short={short}"], f"--compare short={short}: --delays 3: mode "
         "futurertc[short] runs the adapter, trained for delays up to its d_max = 2"),
        (["--compare", f"x={none}"], f"--compare x={none}: {none} holds no exported adapter "
         "(adapter_config.json) (no such folder)"),
        (["--compare", f"x={short}", "--compare", f"x={adapter}"], "the label 'x' is given twice"),
    ]  # fmt: skip
    for extra, message in cases:
        assert _validate(*argv, *extra) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_episodes_can_be_given_per_delay(models, tmp_path):
    """``--episodes 1 2`` with ``--delays 1 3``: one episode at d = 1, two at d = 3, the same
    initial states as a run with one count."""
    policy, adapter = models
    argv = [str(adapter), "--policy", str(policy), *FAST, "--modes", "stale", "--delays", "1", "3"]
    assert _validate(*argv, "--episodes", "1", "2", "--output", str(tmp_path / "per")) == 0
    assert _validate(*argv, "--episodes", "2", "--output", str(tmp_path / "one")) == 0
    per, one = (json.loads((tmp_path / n / "results.json").read_text()) for n in ("per", "one"))
    counts = {d: sum(e["delay"] == d for e in per["episodes"]) for d in (1, 3)}
    assert counts == {1: 1, 3: 2}
    assert per["rows"][1] == one["rows"][1]  # d = 3: the same two episodes either way
    assert "episodes per cell: d=1 1, d=3 2" in (tmp_path / "per" / "results.md").read_text()


def test_gap_analysis_reveals_each_input_and_prints_its_table(models, tmp_path):
    policy, adapter = models
    out = tmp_path / "gap"
    argv = [str(adapter), "--policy", str(policy), "--delays", "2", "--analysis", "gap"]
    assert _validate(*argv, "--output", str(out), *FAST) == 0
    results = json.loads((out / "results.json").read_text())
    names = [r["mode"] for r in results["rows"]]
    assert names == [
        "futurertc", "futurertc/true_state",
        "futurertc/true_scene", "futurertc/true_robot_scene", "futurertc/true_objects_scene",
        "futurertc/true_wrist", "futurertc/true_robot_wrist", "futurertc/true_objects_wrist",
        "futurertc/true_obs", "futurertc/matched_noise", "oracle",
    ]  # fmt: skip
    rows = {r["mode"]: r for r in results["rows"]}
    assert rows["futurertc/true_obs"]["latent_error"] == pytest.approx(0.0, abs=1e-9)
    # the mixed pictures are neither the prediction nor the execution-time frame
    for part in ("robot", "objects"):
        assert rows[f"futurertc/true_{part}_wrist"]["latent_error"] > 0
    assert rows["futurertc/true_state"]["state_error"] == pytest.approx(0.0, abs=1e-6)
    assert rows["futurertc/true_state"]["latent_error"] > 0  # the latents stay predicted
    assert [g["mode"] for g in results["gap"]] == names
    assert (
        "Where `futurertc`'s gap to `oracle` comes from at d = 2"
        in (out / "results.md").read_text()
    )


def test_gap_rows_that_split_robot_and_objects_need_the_built_in_scene(models, tmp_path, capsys):
    policy, adapter = models
    argv = [str(adapter), "--policy", str(policy), "--env", "metaworld:push-v3", "--modes",
            "futurertc/true_robot_wrist", "--output", str(tmp_path), *FAST]  # fmt: skip
    assert _validate(*argv) == 2
    err = capsys.readouterr().err
    assert "futurertc/true_robot_wrist pictures the robot and the objects" in err
    assert "drop it from --modes for --env metaworld:push-v3" in err


def test_gap_analysis_needs_the_adapter(models, tmp_path, capsys):
    policy, _ = models
    argv = ["--policy", str(policy), "--analysis", "gap", "--output", str(tmp_path), *FAST]
    assert _validate(*argv) == 2
    assert "--analysis gap reveals the adapter's inputs" in capsys.readouterr().err


def test_a_folder_without_an_adapter_is_refused(tmp_path, capsys):
    assert _validate(str(tmp_path), "--policy", str(tmp_path)) == 2
    assert "holds no exported adapter" in capsys.readouterr().err


@pytest.mark.integration
def test_workers_give_the_same_results_as_one_process(models, tmp_path):
    policy, adapter = models
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / workers
        args = ["--policy", str(policy), "--delays", "2", "--modes", "futurertc", "te"]
        argv = [str(adapter), *args, "--workers", workers, "--output", str(out), *FAST]
        assert _validate(*argv) == 0
        outs.append(json.loads((out / "results.json").read_text()))
    assert outs[0]["rows"] == outs[1]["rows"]
    assert outs[0]["episodes"] == outs[1]["episodes"]


def test_the_pool_starts_no_more_workers_than_groups_or_cpus():
    from frtc_train.simeval.validation import available_cpus, pool_size

    cpus = available_cpus()
    assert pool_size(64, 3) == min(3, cpus)
    assert pool_size(64, 1000) == cpus
    assert pool_size(4, 0) == 1  # everything was reused
    assert pool_size(1, 50) == 1


def test_workers_above_the_cpus_run_what_one_process_runs(models, tmp_path, capsys):
    """--workers 64 with one group of episodes runs it here (no pool of idle workers)."""
    policy, adapter = models
    argv = [str(adapter), "--policy", str(policy), "--delays", "2", "--modes", "stale",
            "--episodes", "2", "--max-seconds", "0.6", "--execute", "4"]  # fmt: skip
    assert _validate(*argv, "--workers", "64", "--output", str(tmp_path / "many")) == 0
    assert "--workers 64 is above the" in capsys.readouterr().err
    assert _validate(*argv, "--quiet", "--output", str(tmp_path / "one")) == 0
    many, one = (json.loads((tmp_path / n / "results.json").read_text()) for n in ("many", "one"))
    assert many["rows"] == one["rows"]


def test_recipe_path_helper_points_at_model_folder(models):
    from frtc_train.cli.validate import resolve_adapter

    _, adapter = models
    assert resolve_adapter(adapter.parent)[0] == adapter
    assert resolve_adapter(Path(adapter))[0] == adapter


def test_compare_adds_the_other_adapters_futurertc_row(models, tmp_path):
    policy, adapter = models
    out = tmp_path / "cmp"
    argv = [str(adapter), "--policy", str(policy), "--delays", "2", "--compare",
            f"no_lpolicy={adapter}", "--output", str(out), "--no-errors", *FAST]  # fmt: skip
    assert _validate(*argv) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    names = [r["mode"] for r in rows]
    assert names[names.index("futurertc") + 1] == "futurertc[no_lpolicy]"
    same = [r for r in rows if r["mode"].startswith("futurertc")]
    assert same[0]["success_rate"] == same[1]["success_rate"]  # the same adapter twice
    assert same[0]["velocity_boundary"] == same[1]["velocity_boundary"]


def test_compare_with_explicit_modes_still_runs_the_compared_adapter(models, tmp_path):
    """--modes and --compare together: the compared row is not dropped silently."""
    policy, adapter = models
    out = tmp_path / "cmp"
    argv = [str(adapter), "--policy", str(policy), "--delays", "2", "--modes", "futurertc",
            "stale", "--compare", f"no_lpolicy={adapter}", "--output", str(out), "--no-errors",
            *FAST]  # fmt: skip
    assert _validate(*argv) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["futurertc", "futurertc[no_lpolicy]", "stale"]
    named = tmp_path / "named"  # a mode of the label already named: nothing is added
    argv[6:8] = ["scm[no_lpolicy]", "stale"]
    argv[argv.index(str(out))] = str(named)
    assert _validate(*argv) == 0
    rows = json.loads((named / "results.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["scm[no_lpolicy]", "stale"]
    guided = tmp_path / "guided"  # the guided adapter mode is served by a compared adapter too
    argv[6:8] = ["futurertc_rtc", "futurertc_rtc[no_lpolicy]"]
    argv[argv.index(str(named))] = str(guided)
    assert _validate(*argv) == 0
    rows = json.loads((guided / "results.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["futurertc_rtc", "futurertc_rtc[no_lpolicy]"]
    assert rows[0]["success_rate"] == rows[1]["success_rate"]  # the same adapter twice
    assert rows[0]["acceleration_boundary"] == rows[1]["acceleration_boundary"]


def test_a_policy_that_does_not_fit_the_scene_is_refused(tmp_path, capsys):
    from frtc_train.policies.demo_policy.model import save_demo_policy
    from tests.fixtures.validation_factory import tiny_policy_net

    net = tiny_policy_net(cameras=["observation.images.front"])
    policy = save_demo_policy(net, tmp_path / "policy")
    _, adapter = write_models(tmp_path / "m")
    assert _validate(str(adapter), "--policy", str(policy), "--delays", "1", *FAST) == 2
    assert "does not fit the MuJoCo scene" in capsys.readouterr().err


DEBUG_RECIPE = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"
POLICY = ["policy.backend=demo", "policy.checkpoint=x"]
SECTION = ["validate.delays=[2]", "validate.episodes=1", "validate.max_seconds=0.6",
           "validate.execute=4", "validate.modes=[stale,futurertc]"]  # fmt: skip


def test_recipe_validate_section_validates_the_run_after_training(
    models, other_policy, rows_by_policy, tmp_path, capsys
):
    from frtc_train.cli.train import validate_after_training
    from frtc_train.recipe import load_recipe

    _, adapter = models
    policy_keys = ["policy.backend=demo", f"policy.checkpoint={other_policy}"]
    recipe = load_recipe(DEBUG_RECIPE, [*SECTION, *policy_keys])
    assert recipe.task.validate.delays == [2] and recipe.task.validate.episodes == 1
    out = tmp_path / "validation"
    recipe.task.validate.output = str(out)
    assert validate_after_training(recipe, adapter.parent) == 0
    results = json.loads((out / "results.json").read_text())
    settings = results["settings"]
    assert settings["policy_dir"] == str(other_policy) and settings["policy_backend"] == "demo"
    assert settings["adapter_dir"] == str(adapter)
    assert settings["delays"] == [2] and settings["episodes"] == 1
    assert settings["execute"] == 4 and settings["max_seconds"] == 0.6
    assert [(e["mode"], e["delay"], e["index"]) for e in results["episodes"]] == [
        ("stale", 2, 0), ("futurertc", 2, 0),
    ]  # fmt: skip
    rows = results["rows"]
    assert [(r["mode"], r["delay"]) for r in rows] == [("stale", 2), ("futurertc", 2)]
    assert rows == rows_by_policy[other_policy]  # the recipe's policy ran, not the other toy
    assert "frtc-train validate" in capsys.readouterr().out
    recipe.task.validate.enabled = False
    (out / "results.json").unlink()
    assert validate_after_training(recipe, adapter.parent) == 0
    assert not (out / "results.json").exists()


def test_recipe_validate_section_is_skipped_before_the_last_step(models, tmp_path):
    from frtc_train.cli.train import validate_after_training
    from frtc_train.recipe import load_recipe

    policy, adapter = models
    out = tmp_path / "v"
    overrides = [*SECTION, "policy.backend=demo", f"policy.checkpoint={policy}",
                 "train.stop_at=2", f"validate.output={out}"]  # fmt: skip
    assert validate_after_training(load_recipe(DEBUG_RECIPE, overrides), adapter.parent) == 0
    assert not out.exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (SECTION, "set policy.backend and policy.checkpoint"),
        (["validate.episodes=0", *POLICY], "validate.episodes"),
        (["validate.analysis=misalign", *POLICY], "analysis"),
        (["validate.videos=-1", *POLICY], "validate.videos must be >= 0"),
        (["validate.delayz=[2]"], "did you mean 'validate.delays'"),
    ],
)
def test_recipe_validate_section_errors_name_the_key(overrides, message):
    from frtc_train.recipe import RecipeError, load_recipe

    with pytest.raises(RecipeError, match="validate") as err:
        load_recipe(DEBUG_RECIPE, overrides)
    assert message in str(err.value)


def test_recipe_validate_section_passes_videos_on():
    from frtc_train.cli.validate import section_args
    from frtc_train.recipe import load_recipe

    section = load_recipe(DEBUG_RECIPE, [*SECTION, *POLICY, "validate.videos=2"]).task.validate
    args = section_args(section, Path("run"), "demo", "x")
    assert args.videos == 2 and args.delays == [2] and args.execute == 4
    assert args.backend == "demo" and args.policy == Path("x")
    assert args.output == Path("run") / "validation"
    plain = load_recipe(DEBUG_RECIPE, POLICY + SECTION).task.validate
    assert section_args(plain, Path("run"), None, None).videos == 0


def test_validate_defaults_are_the_recipe_sections():
    import argparse

    from frtc_train.cli.validate import add_arguments
    from frtc_train.recipe.validate_section import JPEG_QUALITY, ValidateConfig
    from frtc_train.simeval.validation import ValidationSettings

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args, section = parser.parse_args([]), ValidateConfig()
    settings = ValidationSettings("demo", "p", None, ["stale"], list(section.delays))
    for name in ("delays", "workers", "batch", "execute", "seed", "max_seconds", "videos"):
        assert getattr(args, name) == getattr(section, name), name
    assert args.episodes == [section.episodes]  # one count, or one per delay
    for name in ("episodes", "batch", "execute", "seed", "max_seconds", "videos"):
        assert getattr(settings, name) == getattr(section, name), name
    for name in ("te_decay", "rtc_beta"):  # options the section does not set
        assert getattr(args, name) == getattr(settings, name), name
    # --jpeg-quality left out (None, so that next to --env it can be refused) is the default
    assert args.jpeg_quality is None and settings.jpeg_quality == JPEG_QUALITY


def test_plots_accept_rates_of_0_and_100_percent(tmp_path):
    from frtc_train.simeval.report import plot_success

    rows = [
        {"mode": "oracle", "delay": d, "success_rate": 1.0, "ci95_low": 0.93,
         "ci95_high": 0.9999999999999999} for d in (2, 4)
    ] + [{"mode": "naive_async", "delay": 4, "success_rate": 0.0, "ci95_low": 1e-17,
          "ci95_high": 0.07}]  # fmt: skip
    plot_success({"rows": rows}, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


VIDEO_MODES = ["sync", "futurertc", "oracle"]


def _decode(path: Path) -> list:
    import av

    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def test_videos_put_the_modes_side_by_side_and_leave_the_rows_alone(models, tmp_path, capsys):
    from frtc_train.simeval.videos import TILE

    policy, adapter = models
    common = [str(adapter), "--policy", str(policy), "--delays", "1", "3", "--episodes", "2",
              "--modes", "stale", *VIDEO_MODES, "--max-seconds", "0.6", "--execute", "4",
              "--no-errors", "--quiet"]  # fmt: skip
    plain, filmed = tmp_path / "plain", tmp_path / "filmed"
    assert _validate(*common, "--output", str(plain)) == 0
    capsys.readouterr()
    assert _validate(*common, "--output", str(filmed), "--videos", "1") == 0
    without = json.loads((plain / "results.json").read_text())
    results = json.loads((filmed / "results.json").read_text())
    assert results["rows"] == without["rows"] and results["episodes"] == without["episodes"]
    assert without["videos"] == [] and results["videos"] == ["videos/state_0_d3.mp4"]
    assert f"videos: {filmed / 'videos' / 'state_0_d3.mp4'}" in capsys.readouterr().out
    steps = [e["steps"] for e in results["episodes"] if e["delay"] == 3 and e["index"] == 0
             and e["mode"] in VIDEO_MODES]  # fmt: skip
    assert len(steps) == len(VIDEO_MODES)  # stale is validated but not a video mode
    frames = _decode(filmed / "videos" / "state_0_d3.mp4")
    assert len(frames) == max(steps) + 1  # the first frame, then one per control step
    assert frames[0].shape[1] == len(VIDEO_MODES) * TILE
    assert frames[0].std() > 10  # the scene, not a blank canvas
    assert not (filmed / "videos" / "state_1_d3.mp4").exists()


def test_compose_holds_the_last_frame_and_labels_the_outcome_once_known():
    from frtc_train.simeval.videos import HEADER, LABEL, Clip, compose

    def frames(n: int, value: int) -> list:
        return [np.full((8, 8, 3), value + 10 * k, np.uint8) for k in range(n)]

    clips = [Clip("a", frames(3, 0), 2, 30.0), Clip("b", frames(5, 100), None, 30.0)]
    out = list(compose(clips, "d = 2", tile=16))
    assert len(out) == 5 and out[0].shape == (HEADER + LABEL + 16, 32, 3)
    tile_a = [f[HEADER + LABEL :, :16] for f in out]
    assert np.all(tile_a[2] == 20) and np.all(tile_a[4] == 20)  # held after its last frame
    assert np.all(out[4][HEADER + LABEL :, 17:] == 140)  # column 16 is the seam
    label_a = [f[HEADER + LABEL // 2 : HEADER + LABEL, :16] for f in out]
    assert np.array_equal(label_a[0], label_a[1]) and not np.array_equal(label_a[1], label_a[2])
    assert clips[0].outcome == "success 0.1 s" and clips[1].outcome == "fail"


def test_video_tiles_follow_the_video_modes_as_given():
    from frtc_train.simeval.videos import tile_order

    settings = {"modes": ["sync", "futurertc", "oracle", "futurertc_rtc"],
                "video_modes": ["oracle", "futurertc_rtc", "futurertc"]}  # fmt: skip
    assert tile_order(settings) == ["oracle", "futurertc_rtc", "futurertc", "sync"]
    assert tile_order({"modes": ["sync", "oracle"]}) == ["sync", "oracle"]  # older results


def test_videos_need_a_validated_video_mode(models, tmp_path, capsys):
    policy, adapter = models
    argv = [str(adapter), "--policy", str(policy), "--delays", "1", "--modes", "stale",
            "--videos", "1", "--output", str(tmp_path), *FAST]  # fmt: skip
    assert _validate(*argv) == 2
    assert "none of the video modes" in capsys.readouterr().err


@pytest.mark.integration
def test_videos_from_workers_match_one_process(models, tmp_path):
    policy, adapter = models
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / workers
        argv = [str(adapter), "--policy", str(policy), "--delays", "2", "--modes", "sync",
                "futurertc", "--videos", "1", "--workers", workers, "--output", str(out),
                *FAST]  # fmt: skip
        assert _validate(*argv) == 0
        outs.append(json.loads((out / "results.json").read_text()))
    assert outs[0]["rows"] == outs[1]["rows"] and outs[0]["videos"] == outs[1]["videos"]
    one, two = (_decode(tmp_path / w / "videos" / "state_0_d2.mp4") for w in ("1", "2"))
    assert len(one) == len(two) and all(np.array_equal(a, b) for a, b in zip(one, two, strict=True))


def test_the_misalignment_table_needs_no_adapter(models, tmp_path, capsys):
    policy, _ = models
    out = tmp_path / "mis"
    status = _validate(
        "--policy", str(policy), "--delays", "2", "--analysis", "misalignment", "--modes",
        "sync", "--output", str(out), "--no-errors", *FAST,
    )  # fmt: skip
    assert status == 0
    results = json.loads((out / "results.json").read_text())
    assert len(results["rows"]) == 10 and results["settings"]["adapter_dir"] is None
    assert _validate("--policy", str(policy), "--modes", "futurertc", *FAST) == 2
    assert "mode futurertc needs an adapter" in capsys.readouterr().err


def test_the_scene_comes_from_the_policy_and_a_contradiction_is_refused(tmp_path, capsys):
    from frtc_train.policies.demo_policy.model import save_demo_policy
    from tests.fixtures.validation_factory import tiny_policy_net

    net = tiny_policy_net()
    net.config.robot_type = "frtc_sim_push_relative"  # trained on a push-relative dataset
    policy = save_demo_policy(net, tmp_path / "policy")
    out = tmp_path / "out"
    argv = ["--policy", str(policy), "--delays", "1", "--modes", "stale", "--no-errors"]
    assert _validate(*argv, "--output", str(out), *FAST) == 0
    assert json.loads((out / "results.json").read_text())["settings"]["scene"] == "push-relative"
    assert _validate(*argv, "--scene", "push", "--output", str(out), *FAST) == 2
    assert "trained on the 'push-relative' scene" in capsys.readouterr().err


def test_evaluate_policy_runs_validates_sync_episodes_row_for_row(models, tmp_path):
    """evaluate-policy is validate's sync mode: the same episodes (side by side, as validate
    groups them), the same steps, chunks and final distances, with one worker or two."""
    policy, _ = models
    common = ["--seed", "3", "--max-seconds", "0.8", "--execute", "4", "--batch", "2"]
    assert _validate("--policy", str(policy), "--modes", "sync", "--delays", "2", "--episodes", "3",
                     "--output", str(tmp_path / "v"), "--quiet", *common) == 0  # fmt: skip
    validated = json.loads((tmp_path / "v" / "results.json").read_text())["episodes"]
    for workers in ("1", "2"):
        report = tmp_path / f"eval{workers}.json"
        argv = ["evaluate-policy", str(policy), "--episodes", "3", "--delay", "2", "--workers",
                workers, "--report", str(report), "--quiet", *common]  # fmt: skip
        assert main(argv) == 0
        evaluated = json.loads(report.read_text())["episodes"]
        keys = ("index", "success", "steps", "chunks", "final_distance")
        assert [[e[k] for k in keys] for e in evaluated] == [
            [v[k] for k in keys] for v in validated
        ]

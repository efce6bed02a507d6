"""``frtc-train info`` on everything a user points it at: a recipe, a run folder mid-training or
finished, one of its checkpoints (or a file of one), an exported model; and, in one line naming
what it is, a cache, a dataset, a policy checkpoint, an empty folder, a damaged checkpoint or one
of a newer frtc."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.locks import FolderLock
from frtc_train.cli.main import main
from frtc_train.trainer.loop import LOCK_FILE
from tests.fixtures.dataset_factory import tiny_lerobot_dataset  # noqa: F401 (a fixture)
from tests.fixtures.debug_runs import DEBUG, debug_cache, train_debug


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A cache, a finished 4-step debug run and one stopped at step 2."""
    root = tmp_path_factory.mktemp("info")
    cache = debug_cache(root / "cache", [12, 10, 9])
    train_debug(cache, root / "finished")
    train_debug(cache, root / "stopped", "train.stop_at=2")
    return {"cache": cache, "finished": root / "finished", "stopped": root / "stopped"}


def info(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["info", *argv, "--repeats", "1"])
    out, err = capsys.readouterr()
    return code, out, err


def line(out: str, heading: str) -> str:
    return next(row for row in out.splitlines() if row.startswith(heading))


def test_a_run_folder_says_how_far_it_got_and_describes_its_model(
    runs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = info(capsys, str(DEBUG), f"data.cache={runs['cache']}")
    assert code == 0
    params = line(out, "parameters")  # the recipe's model: the run's has the same count
    code, out, _ = info(capsys, str(runs["finished"]))
    assert code == 0, out
    assert line(out, "run") == f"run         {runs['finished']} (kind adapter)"
    assert line(out, "progress") == "progress    step 4 of 4: finished"
    assert line(out, "checkpoints") == "checkpoints step_00000002, step_00000004"
    assert line(out, "eval").startswith("eval        step 4: latent_mse ")
    assert "(stale " in line(out, "eval") and "(roll-forward " in line(out, "eval")
    assert line(out, "model").endswith("checkpoints/step_00000004/model")
    assert line(out, "parameters") == params and "ms per forward" in out
    code, out, _ = info(capsys, str(runs["stopped"]))
    assert code == 0
    assert line(out, "progress") == (
        "progress    step 2 of 4: stopped; its training command resumes it (resume: auto)"
    )
    assert line(out, "eval").startswith("eval        step 2: ")


def test_a_checkpoint_a_file_of_one_and_an_exported_model(
    runs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    step2 = runs["finished"] / "checkpoints" / "step_00000002"
    for target in (step2, step2 / "weights.safetensors", step2 / "trainer_state.json"):
        code, out, err = info(capsys, str(target))
        assert code == 0, err
        assert line(out, "progress") == (
            "progress    step 2 of 4: resume=checkpoints/step_00000002 continues it"
        )
        assert "written by 1 process(es)" in line(out, "checkpoint ")
        assert line(out, "eval").startswith("eval        step 2: ")  # its own step's row
    for target in (runs["finished"] / "model", runs["finished"] / "model" / "adapter.safetensors"):
        code, out, err = info(capsys, str(target))
        assert code == 0, err
        assert line(out, "model") == f"model       {runs['finished'] / 'model'}"
        assert "observation.images.front 2x3x8" in line(out, "shape")


def test_a_run_training_now_says_so(
    runs: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(runs["stopped"], run)
    lock = FolderLock(run / LOCK_FILE)  # what a training run holds
    try:
        code, out, _ = info(capsys, str(run))
    finally:
        lock.release(remove=True)
    assert code == 0
    assert line(out, "progress").startswith("progress    step 2 of 4: training now (pid ")
    code, out, _ = info(capsys, str(run))
    assert "training now" not in out


def test_what_info_does_not_describe_is_named_in_one_line(
    runs: dict[str, Path],
    tiny_lerobot_dataset: Path,  # noqa: F811 (the fixture imported above)
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    (tmp_path / "empty").mkdir()
    policy = tmp_path / "policy"
    policy.mkdir()  # what LeRobot's save_pretrained writes first (config.json names the type)
    (policy / "config.json").write_text(json.dumps({"type": "smolvla", "n_obs_steps": 1}))
    partial = runs["finished"] / "checkpoints" / ".tmp-step_00000006"
    partial.mkdir()
    try:
        cases = [
            ([str(runs["cache"])], "is a latent cache, not a recipe or run: frtc-data cache-info"),
            ([str(tiny_lerobot_dataset)], "is a LeRobot dataset, not a recipe or run"),
            ([str(policy)], "is a smolvla policy checkpoint, not a recipe or run"),
            ([str(tmp_path / "empty")], "is an empty folder"),
            ([str(partial)], "was still being written"),
            ([str(runs["finished"]), "optim.lr=1"], "overrides apply to a recipe only"),
        ]
        for argv, message in cases:
            code, out, err = info(capsys, *argv)
            assert code == 2 and out == "", (argv, out)
            assert len(err.strip().splitlines()) == 1 and message in err, (argv, err)
    finally:
        partial.rmdir()


def test_a_damaged_or_newer_checkpoint_is_named_with_what_to_do(
    runs: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    damaged = tmp_path / "damaged"
    shutil.copytree(runs["finished"], damaged)
    weights = damaged / "checkpoints" / "step_00000004" / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])  # a full disk
    code, _, err = info(capsys, str(damaged / "checkpoints" / "step_00000004"))
    assert code == 2
    assert "step_00000004 is damaged: weights.safetensors cannot be read" in err
    assert "resume from an older one (resume=checkpoints/step_00000002)" in err
    # the run itself is described at its newest usable checkpoint, the damage named
    code, out, err = info(capsys, str(damaged))
    assert code == 0 and err == ""
    assert "progress    step 2 of 4: stopped at its newest usable checkpoint; " in out
    assert "resume=checkpoints/step_00000002 continues it" in out
    damage = next(line for line in out.splitlines() if line.startswith("damaged "))
    assert "step_00000004 is damaged: weights.safetensors cannot be read" in damage
    (damaged / "checkpoints" / "step_00000002" / "trainer_state.json").write_text("{")
    code, _, err = info(capsys, str(damaged))  # none left that reads: the newest one's damage
    assert code == 2 and "step_00000004 is damaged" in err
    assert "no older checkpoint is left" not in err
    with pytest.raises(FrtcUserError, match=r"cannot be read .*resume=checkpoints/step_00000002"):
        train_debug(runs["cache"], damaged, "train.steps=6")  # training says the same

    newer = tmp_path / "newer"
    shutil.copytree(runs["finished"], newer)
    state = newer / "checkpoints" / "step_00000004" / "trainer_state.json"
    state.write_text(json.dumps({**json.loads(state.read_text()), "version": 2}))
    code, _, err = info(capsys, str(newer))
    assert code == 2 and "version 2, written by a newer frtc" in err and "upgrade frtc" in err
    with pytest.raises(FrtcUserError, match="written by a newer frtc"):
        train_debug(runs["cache"], newer, "train.steps=6")


@pytest.mark.integration
def test_real_vla_checkpoints_are_named_as_policies(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The tiny SmolVLA and pi0.5 folders of frtc_train/testing/tiny_vla.py (LeRobot's own
    save_pretrained layout)."""
    from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla

    for name, build in (("smolvla", build_tiny_smolvla), ("pi05", build_tiny_pi05)):
        folder = build(tmp_path / name)
        capsys.readouterr()  # what building printed
        code, out, err = info(capsys, str(folder))
        assert code == 2 and out == ""
        assert f"is a {name} policy checkpoint, not a recipe or run" in err
        assert "policy.checkpoint" in err


def test_a_demo_policy_checkpoint_is_described(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A demo policy's exported ``model/`` folder was refused with "pass ... an exported model/
    folder", the very thing it was given; it is now described from its files' headers."""
    from safetensors.torch import load_file

    from frtc_train.policies.demo_policy.model import save_demo_policy
    from tests.fixtures.validation_factory import tiny_policy_net

    net = tiny_policy_net(8)
    net.config.fps = 50.0
    folder = save_demo_policy(net, tmp_path / "model")
    code, out, err = info(capsys, str(folder))
    assert code == 0, err
    cameras = ", ".join(net.encoder.config.cameras)
    assert line(out, "policy").startswith(f"policy      {folder} (frtc demo policy")
    assert f"cameras [{cameras}]" in line(out, "inputs") and "state 4" in line(out, "inputs")
    assert line(out, "chunk").startswith("chunk       8 actions of width 4")
    assert "at 50 fps" in line(out, "chunk")
    params = sum(t.numel() for t in load_file(str(folder / "model.safetensors")).values())
    assert line(out, "parameters") == f"parameters  {params:,} ({params / 1e6:.2f} M)"

"""The run folder against what users point it at: other folders, finished, changed and
interrupted runs. Every refusal comes before anything is written."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.cli.main import main
from frtc_train.trainer import checkpoint
from frtc_train.trainer.loop import LOCK_FILE, fixed_changes
from tests.fixtures.debug_runs import DEBUG, debug_cache, steps_logged, train_debug
from tests.fixtures.latent_cache_factory import write_latent_cache
from tests.fixtures.processes import default_sigint


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "cache"
    return debug_cache(root, [12, 10, 9])


train = train_debug


def test_an_unrelated_folder_is_refused_and_left_untouched(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "project"
    (out / "model").mkdir(parents=True)
    (out / "model" / "weights.bin").write_text("precious")
    (out / "notes.txt").write_text("notes")
    with pytest.raises(FrtcUserError, match=r"holds files that are not a frtc-train run \(model"):
        train(cache, out)
    assert sorted(p.name for p in out.rglob("*")) == ["model", "notes.txt", "weights.bin"]


def test_the_cache_folder_as_output_dir_is_refused(cache: Path) -> None:
    before = sorted(p.name for p in cache.iterdir())
    with pytest.raises(FrtcUserError, match="choose a new or empty folder"):
        train(cache, cache)
    assert sorted(p.name for p in cache.iterdir()) == before


def test_a_file_as_output_dir_is_refused(cache: Path, tmp_path: Path) -> None:
    (tmp_path / "out").write_text("x")
    with pytest.raises(FrtcUserError, match="is a file; name a folder"):
        train(cache, tmp_path / "out")


def test_an_empty_folder_and_a_users_own_recipe_file(cache: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    train(cache, tmp_path / "empty", "train.steps=1")  # an empty folder is a fine run folder
    assert (tmp_path / "empty" / "model").is_dir()
    own = tmp_path / "mine"
    own.mkdir()
    (own / "recipe.yaml").write_text("# my notes\nkind: adapter\n")  # not a resolved recipe
    with pytest.raises(FrtcUserError, match=r"not a frtc-train run \(recipe.yaml\)"):
        train(cache, own)
    assert (own / "recipe.yaml").read_text() == "# my notes\nkind: adapter\n"


def test_a_run_past_train_steps_is_refused_before_anything_is_written(
    cache: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    train(cache, out)  # 4 steps
    recipe_before = (out / "recipe.yaml").read_text()
    with pytest.raises(FrtcUserError, match=r"is at step 4, past train.steps=2; set train.steps"):
        train(cache, out, "train.steps=2")
    assert (out / "recipe.yaml").read_text() == recipe_before  # still says 4 steps


def test_a_finished_run_says_there_is_nothing_to_train(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    train(cache, out)
    capsys.readouterr()
    train(cache, out)
    printed = capsys.readouterr().out
    assert "nothing to train: the run is already at step 4 (train.steps 4)" in printed
    assert steps_logged(out) == [1, 2, 3, 4]


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ("seed=1", "seed"),
        ("data.chunk_size=5", "data.chunk_size"),
        ("data.d_max=3", "data.d_max"),
        ("adapter.rollforward.mode=delta", "adapter.rollforward.mode"),  # same shapes
    ],
)
def test_a_recipe_change_that_does_not_fit_the_checkpoint_names_the_key(
    cache: Path, tmp_path: Path, change: str, named: str
) -> None:
    out = tmp_path / "run"
    train(cache, out, "train.steps=2")
    with pytest.raises(FrtcUserError) as info:
        train(cache, out, "train.steps=4", change)
    message = str(info.value)
    assert "does not fit this recipe" in message
    assert f"the recipe changed since then in {named}" in message or (
        f"its weights were learnt for {named} 'absolute', not 'delta'" in message
    )
    assert str(out / "recipe.yaml") in message and "resume=never" not in message


def test_another_world_size_says_how_many_processes_to_use(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(cache, out, "train.steps=2")
    state_file = out / "checkpoints" / "step_00000002" / checkpoint.STATE_FILE
    state = json.loads(state_file.read_text())
    state_file.write_text(json.dumps({**state, "world_size": 2}))  # as a 2-process run wrote it
    with pytest.raises(FrtcUserError, match="resume with torchrun --nproc-per-node 2"):
        train(cache, out, "train.steps=4")


def test_resume_names_a_checkpoint_relative_to_the_run_folder(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(cache, out, "train.checkpoint_every=1", "train.keep_checkpoints=0")
    train(cache, out, "resume=checkpoints/step_00000002", "train.steps=5")
    assert steps_logged(out) == [1, 2, 3, 4, 5]  # rows 3 and 4 of the first run are replaced


def test_a_restart_from_an_earlier_checkpoint_logs_each_step_once(
    cache: Path, tmp_path: Path
) -> None:
    """A run killed after logging steps 3 and 4 but before checkpointing them (and mid-line)."""
    out = tmp_path / "run"
    train(cache, out, "train.checkpoint_every=2", "train.keep_checkpoints=0")
    root = out / "checkpoints"
    shutil.rmtree(root / "step_00000004")
    (root / "latest").unlink()
    with (out / "train.jsonl").open("a") as log:
        log.write('{"step": 5, "loss"')  # a torn last line
    (root / ".tmp-step_00000005").mkdir()  # a checkpoint write that was cut off
    train(cache, out)
    assert steps_logged(out) == [1, 2, 3, 4]
    assert sorted(set(steps_logged(out, "eval.jsonl"))) == [2, 4]
    assert not list(root.glob(".tmp-*"))


def test_a_bad_device_name_is_a_user_error(cache: Path, tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="device 'gpu' is not a torch device"):
        train(cache, tmp_path / "run", "device=gpu")


@pytest.mark.integration
def test_ctrl_c_says_how_to_resume_and_the_same_command_resumes(
    cache: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "frtc_train.cli.main", str(DEBUG), f"data.cache={cache}",
            f"output_dir={out}", "train.steps=1000000", "train.checkpoint_every=5",
            "train.eval_every=0"]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(
        argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=default_sigint,  # a shell's background job ignores SIGINT; Ctrl-C does not
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while checkpoint.latest_checkpoint(out / "checkpoints") is None:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr[-2000:]
    assert "frtc-train: stopped; the same command resumes from" in stdout
    reached = checkpoint.latest_checkpoint(out / "checkpoints")
    assert reached is not None
    step = int(reached.name.removeprefix("step_"))
    assert main([*argv[3:-3], f"train.steps={step + 2}", "train.eval_every=0"]) == 0
    assert steps_logged(out) == list(range(1, step + 3))


def test_a_finished_run_leaves_no_lock_file(cache: Path, tmp_path: Path) -> None:
    """The lock lasts as long as the run: afterwards the folder holds only the run's outputs."""
    out = tmp_path / "run"
    train(cache, out, "train.steps=2")
    assert not (out / LOCK_FILE).exists()
    train(cache, out, "train.steps=3")  # and the same command continues it
    assert steps_logged(out) == [1, 2, 3] and not (out / LOCK_FILE).exists()


def test_the_roll_forward_is_fixed_on_resume() -> None:
    """A checkpoint's weights load under another roll-forward (the same shapes), but were not
    trained for it."""
    old = {"data": {"cameras": ["front"]}, "adapter": {"rollforward": {"mode": "delta"}}}
    body = {**old, "adapter": {"rollforward": {"mode": "delta", "frame": "body"}}}
    assert fixed_changes(old, body) == ["adapter.rollforward.frame"]
    assert fixed_changes(old, {**old, "optim": {"lr": 1.0}}) == []


def test_the_camera_order_is_fixed_on_resume_whatever_the_spelling(tmp_path: Path) -> None:
    """The cameras are compared as the keys they resolve to: short names or null (the cache's
    order) resume a run of the same order, and another order is refused."""
    two = {"observation.images.front": ((2, 3), 8, "float16"),
           "observation.images.wrist": ((2, 3), 8, "float16")}  # fmt: skip
    cache = write_latent_cache(tmp_path / "cache", [12, 10, 9], cameras=two, values="random")
    out = tmp_path / "run"
    train(cache, out, "train.steps=2", "data.cameras=null")
    train(cache, out, "train.steps=3", "data.cameras=[front, wrist]")  # the same order
    with pytest.raises(FrtcUserError, match=r"learnt for the cameras \['observation.images.front'"):
        train(cache, out, "train.steps=4", "data.cameras=[wrist, front]")
    train(cache, out, "train.steps=4", "data.cameras=[observation.images.front, wrist]")
    assert steps_logged(out) == [1, 2, 3, 4]

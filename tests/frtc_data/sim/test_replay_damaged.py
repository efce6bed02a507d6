"""``frtc-data replay`` on a faithful sim dataset and on copies of it that were cut off or edited:
the faithful one replays exactly, every damaged one is one line naming what is wrong (exit 2),
and an episode named twice is refused rather than counted twice."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from frtc_data.cli.main import main as frtc_data
from tests.fixtures.sim_teleop import teleop_frames

FRAMES = 40  # frames kept of each teleop episode (a prefix replays as exactly as the whole)


def _episode(index: int) -> dict[str, np.ndarray]:
    """The first FRAMES ticks of teleop episode (0, index) as dataset columns."""
    return teleop_frames(0, index, frames=FRAMES)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two episodes written by LeRobot's own writer (no cameras: replay reads none)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    episodes = [_episode(0), _episode(1)]
    features = {
        key: {"dtype": "float32", "shape": (values.shape[1],), "names": None}
        for key, values in episodes[0].items()
    }
    root = tmp_path_factory.mktemp("replay") / "ds"
    ds = LeRobotDataset.create(
        "frtc/s27-replay", fps=30, features=features, root=root, robot_type="frtc_sim_push"
    )
    for frames in episodes:
        for f in range(FRAMES):
            ds.add_frame({**{k: v[f] for k, v in frames.items()}, "task": "push"})
        ds.save_episode()
    ds.finalize()
    return root


def _data_file(root: Path) -> Path:
    (path,) = sorted((root / "data").glob("*/*.parquet"))
    return path


def _edit_rows(keep: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Callable[[Path], None]:
    """An edit that keeps the rows where ``keep(episode_index, frame_index)``."""

    def edit(root: Path) -> None:
        table = pq.read_table(_data_file(root))
        episode = table.column("episode_index").to_numpy()
        frame = table.column("frame_index").to_numpy()
        pq.write_table(table.take(np.flatnonzero(keep(episode, frame))), _data_file(root))

    return edit


def _edit_column(key: str, change: Callable[[list], list]) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        table = pq.read_table(_data_file(root))
        values = change(table.column(key).to_pylist())
        column = pa.array(values, type=pa.list_(pa.float32()))
        pq.write_table(
            table.set_column(table.schema.get_field_index(key), key, column), _data_file(root)
        )

    return edit


def _cut_off(root: Path) -> None:
    data = _data_file(root).read_bytes()
    _data_file(root).write_bytes(data[: len(data) // 2])


def _drop_initial_state(root: Path) -> None:
    pq.write_table(pq.read_table(_data_file(root)).drop(["sim.initial_state"]), _data_file(root))


def _nan_at_5(rows: list) -> list:
    return [[float("nan")] * 4 if i == 5 else r for i, r in enumerate(rows)]


DAMAGE = {  # name -> (edit, what the error says)
    "cut-off data file": (_cut_off, "is not a readable parquet file"),
    "column dropped": (_drop_initial_state, "has no 'sim.initial_state' column"),
    "NaN action": (_edit_column("action", _nan_at_5), "'action' at frame 5 is not finite"),
    "3-wide action": (
        _edit_column("action", lambda rows: [r[:3] for r in rows]),
        "'action' is 3 wide; the sim arm has 4 joints",
    ),
    "last episode lost": (
        _edit_rows(lambda e, f: e == 0),
        "lists 2 episodes but its data files hold 1 (episode 1 is missing)",
    ),
    "episode tail lost": (
        _edit_rows(lambda e, f: (e == 0) | (f < 10)),
        f"lists {2 * FRAMES} frames but its data files hold {FRAMES + 10}",
    ),
    "no rows": (_edit_rows(lambda e, f: e < 0), "holds no frames"),
}


def test_the_faithful_dataset_replays_exactly(
    dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert frtc_data(["replay", str(dataset), "--quiet", "--tolerance", "1e-6"]) == 0
    assert f"replayed 2 episodes ({2 * FRAMES} frames): max state error 0 " in (
        capsys.readouterr().out
    )


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_damaged_dataset_is_one_line_exit_2(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    edit, said = DAMAGE[damage]
    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    edit(root)
    capsys.readouterr()
    assert frtc_data(["replay", str(root)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert said in lines[0] and captured.out == ""


def test_frames_missing_inside_an_episode_are_named(dataset: Path, tmp_path: Path) -> None:
    """Rows 10..19 of episode 0 removed and info.json's count edited to match: the episode's
    frame indices jump, so its actions cannot be lined up with its states."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.sim.replay import replay_dataset

    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    _edit_rows(lambda e, f: (e == 1) | (f < 10) | (f >= 20))(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    info["total_frames"] -= 10
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(FrtcUserError, match="episode 0 has frame_index 20 where frame 10 belongs"):
        replay_dataset(root)


def test_an_episode_named_twice_is_refused_not_counted_twice(
    dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert frtc_data(["replay", str(dataset), "--episodes", "1", "0", "1"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "episode 1 is named more than once" in captured.err

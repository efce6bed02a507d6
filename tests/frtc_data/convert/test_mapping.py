"""The mapping schema: issue 2's YAML shape loads, mistakes name their path and the nearest key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from frtc_data.convert.mapping import load_mapping, parse_mapping
from frtc_data.errors import MappingError
from frtc_data.presets import load_preset, overlay, preset_names, resolve_mapping

ISSUE_EXAMPLE = """
fps: 30                 # output rate (required)
robot_type: my_arm      # -> info.json
task: "pick the cube"   # default task of every episode
clock: header
max_age: 0.1
on_stale: hold
features:
  observation.images.front: {topic: /cam_front/image_raw/compressed, resize: [240, 320]}
  observation.state: [{topic: /follower/joint_states, field: position}]
  action: [{topic: /leader/joint_states, field: position, select: [0, 1, 2, 3, 4, 5]}]
"""


def base(**extra: object) -> dict:
    return {
        "fps": 10,
        "features": {"observation.state": {"topic": "/j", "field": "position"}},
        **extra,
    }


def test_issue_example_loads_with_every_field(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(ISSUE_EXAMPLE)
    m = load_mapping(path)
    assert (m.fps, m.robot_type, m.task, m.clock, m.on_stale) == (
        30,
        "my_arm",
        "pick the cube",
        "header",
        "hold",
    )
    assert m.max_age_s == 0.1
    cam, state, action = m.features
    assert cam.key == "observation.images.front" and cam.sources[0].resize == (240, 320)
    assert state.sources[0].fields == ("position",)
    assert action.sources[0].select == (0, 1, 2, 3, 4, 5)
    assert m.topics() == [
        "/cam_front/image_raw/compressed",
        "/follower/joint_states",
        "/leader/joint_states",
    ]


def test_defaults_max_age_three_ticks_and_inf() -> None:
    m = parse_mapping(base())
    assert m.clock == "header" and m.on_stale == "hold" and m.episodes is None
    assert m.max_age_ns(m.features[0].sources[0]) == pytest.approx(3 / 10 * 1e9)
    inf = parse_mapping(base(max_age=math.inf))
    assert math.isinf(inf.max_age_ns(inf.features[0].sources[0]))


def test_yaml_inf_and_per_source_max_age_and_latched(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(
        "fps: 20\nmax_age: .inf\nfeatures:\n"
        "  observation.state:\n"
        "    - {topic: /a, field: [x, y], max_age: 0.05}\n"
        "    - {topic: /scene, field: data, latched: true}\n"
    )
    m = load_mapping(path)
    a, scene = m.features[0].sources
    assert a.fields == ("x", "y") and m.max_age_ns(a) == pytest.approx(0.05e9)
    assert scene.latched and math.isinf(m.max_age_ns(scene))


def test_derived_and_split() -> None:
    m = parse_mapping(
        base(
            features={
                "observation.state": [{"topic": "/j", "field": "position"}],
                "action": {"from": "observation.state", "shift": 1},
            },
            episodes={"split_on": "/marker", "task_field": "data"},
        )
    )
    action = m.feature("action")
    assert action.derived is not None and action.derived.shift == 1 and not action.sources
    assert m.episodes is not None and m.episodes.split_on == "/marker"
    assert m.topics() == ["/j", "/marker"]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (base(fsp=3), "at 'fsp': unknown key 'fsp' (did you mean 'fps'?)"),
        (
            {"fps": 5, "features": {"action": [{"topic": "/a", "feild": "x"}]}},
            "at 'features.action[0].feild': unknown key 'feild' (did you mean 'field' or 'frame'?)",
        ),
        (base(clock="headers"), "'headers' is not one of header, log (did you mean 'header'?)"),
        (base(on_stale="drop"), "at 'on_stale'"),
        (base(max_age=0), "expected seconds > 0"),
        (base(fps=2.5), "at 'fps': expected an integer"),
        ({"features": {}}, "missing required key 'fps'"),
        (
            base(episodes={"split": "/m"}),
            "at 'episodes.split': unknown key 'split' (did you mean 'split_on'?)",
        ),
        (
            {"fps": 5, "features": {"action": {"from": "observation.stat", "shift": 1}}},
            "from: 'observation.stat' is not a feature",
        ),
        ({"fps": 5, "features": {"a": {"topic": "/x", "resize": [10]}}}, "at 'features.a.resize'"),
        ({"fps": 5, "features": {"a": {"field": "x"}}}, "missing required key 'topic'"),
        ({"fps": 5, "features": {"a": {"topic": "/x", "select": []}}}, "at 'features.a.select'"),
        ({"fps": 5, "features": {"a": {"from": "b", "shift": 0}, "b": {"topic": "/x"}}}, "shift"),
    ],
)
def test_mistakes_name_path_and_nearest_key(data: dict, message: str) -> None:
    with pytest.raises(MappingError) as err:
        parse_mapping(data, origin="m.yaml")
    text = str(err.value)
    assert text.startswith("m.yaml") and message in text and "\n" not in text


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match="not found"):
        load_mapping(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("fps: [1,\n")
    with pytest.raises(MappingError, match="not valid YAML"):
        load_mapping(bad)


NOT_TEXT = [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "is a binary file, not YAML text"),
    ("fps: 30\ntask: 'caf\u00e9'\n".encode("latin-1"), "is not UTF-8 text (byte 0xe9 on line 2)"),
    ("fps: 30\n".encode("utf-16"), "is UTF-16 text: save it as UTF-8"),
]


@pytest.mark.parametrize(("raw", "message"), NOT_TEXT)
def test_mapping_file_that_is_not_utf8_text(tmp_path: Path, raw: bytes, message: str) -> None:
    path = tmp_path / "m.yaml"
    path.write_bytes(raw)
    for load in (lambda: load_mapping(path), lambda: resolve_mapping(path, "aloha")):
        with pytest.raises(MappingError) as err:
            load()
        text = str(err.value)
        assert str(path) in text and message in text and "\n" not in text


def test_utf8_with_bom_and_non_ascii_text_loads(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    text = "fps: 10\ntask: 'café'\nfeatures: {observation.state: {topic: /j}}\n"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    m = load_mapping(path)
    assert m.fps == 10 and m.task == "café"


@pytest.mark.parametrize(
    ("text", "got"),
    [
        ("- fps: 30\n- features: {}\n", "got a list of 2 items"),
        ("hello\n", "got a str ('hello')"),
        ("", "got nothing (the file is empty)"),
    ],
)
def test_top_level_must_be_a_mapping(tmp_path: Path, text: str, got: str) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    for load in (lambda: load_mapping(path), lambda: resolve_mapping(path, "aloha")):
        with pytest.raises(MappingError) as err:
            load()
        assert str(err.value) == (
            f"{path}: the top level must be a mapping of keys (fps: ..., features: ...), {got}"
        )


def test_aloha_preset_layout() -> None:
    assert "aloha" in preset_names()
    m = resolve_mapping(None, "aloha")
    topics = set(m.topics())
    assert {f"/camera_{c}/color/image_raw" for c in "flr"} <= topics
    state = [s.topic for s in m.feature("observation.state").sources]
    action = [s.topic for s in m.feature("action").sources]
    assert state == ["/puppet/joint_left", "/puppet/joint_right"]
    assert action == ["/master/joint_left", "/master/joint_right"]


def test_mapping_overlays_preset(tmp_path: Path) -> None:
    top = tmp_path / "top.yaml"
    top.write_text(
        "fps: 50\nfeatures:\n"
        "  observation.images.cam_high: {topic: /camera_f/color/image_raw, resize: [240, 320]}\n"
        "  observation.images.cam_right_wrist: null\n"
    )
    m = resolve_mapping(top, "aloha")
    assert m.fps == 50 and m.robot_type == "aloha"
    assert m.feature("observation.images.cam_high").sources[0].resize == (240, 320)
    assert "observation.images.cam_right_wrist" not in [f.key for f in m.features]
    assert overlay(load_preset("aloha"), {})["features"] == load_preset("aloha")["features"]


def test_unknown_preset_and_nothing_given() -> None:
    with pytest.raises(MappingError, match="did you mean 'aloha'"):
        resolve_mapping(None, "alhoa")
    with pytest.raises(MappingError, match="--mapping"):
        resolve_mapping(None, None)

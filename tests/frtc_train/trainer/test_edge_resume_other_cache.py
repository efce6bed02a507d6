"""A resume pointed at another latent cache of the same shapes (`data.cache=` changed, or the
cache rebuilt in place with another encoder): the checkpoint's weights and normalisation
buffers were learnt on the old latents, so it is refused; the same cache moved elsewhere, or
rebuilt with another compute dtype, resumes (docs/training.md, "Run folder")."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.errors import FrtcUserError
from tests.fixtures.debug_runs import CAMS, train_debug
from tests.fixtures.latent_cache_factory import write_latent_cache

LENGTHS = [12, 10, 9]


def cache_of(root: Path, encoder: EncoderIdentity, fingerprint: str = "test") -> Path:
    """A random debug-shaped cache whose manifest records ``encoder`` and ``fingerprint``."""
    write_latent_cache(root, LENGTHS, cameras=CAMS, values="random", seed=3, encoder=encoder)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["dataset_fingerprint"] = fingerprint
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


DEMO_A = EncoderIdentity(name="demo", config={"dim": 8, "dtype": "float32"}, weights_sha256="aa")
DEMO_B = EncoderIdentity(name="demo", config={"dim": 8, "dtype": "float32"}, weights_sha256="bb")


@pytest.mark.parametrize(
    ("encoder", "fingerprint", "differs"),
    [(DEMO_B, "test", "encoder weights_sha256"), (DEMO_A, "other", "dataset")],
    ids=["other-encoder", "other-dataset"],
)
def test_a_resume_on_another_cache_of_the_same_shapes_is_refused(
    tmp_path: Path, encoder: EncoderIdentity, fingerprint: str, differs: str
) -> None:
    """It used to resume with only a note (`the recipe changed since ...: data.cache`),
    training the old weights on another encoder's latents and exporting a config that names
    the new encoder."""
    first = cache_of(tmp_path / "a", DEMO_A)
    other = cache_of(tmp_path / "b", encoder, fingerprint)
    out = tmp_path / "run"
    train_debug(first, out, "train.stop_at=2")
    with pytest.raises(FrtcUserError) as err:
        train_debug(other, out)
    message = str(err.value)
    assert "step_00000002 does not fit this recipe" in message
    assert f"another latent cache than {other} (they differ in {differs})" in message
    assert "changed since then in data.cache" in message and "\n" not in message
    assert not (out / "checkpoints" / "step_00000004").exists()


def test_the_same_cache_moved_or_in_another_compute_dtype_resumes(tmp_path: Path) -> None:
    first = cache_of(tmp_path / "a", DEMO_A)
    out = tmp_path / "run"
    train_debug(first, out, "train.stop_at=2")
    moved = tmp_path / "moved"
    shutil.copytree(first, moved)
    bf16 = EncoderIdentity(name="demo", config={"dim": 8, "dtype": "bfloat16"}, weights_sha256="aa")
    manifest = json.loads((moved / "manifest.json").read_text())
    manifest["encoder"] = bf16.to_json()
    (moved / "manifest.json").write_text(json.dumps(manifest))
    train_debug(moved, out)
    assert (out / "checkpoints" / "step_00000004").is_dir()

"""A LeRobot ``pretrained_model`` folder as users bring it: found and checked before loading.

:func:`resolve_checkpoint_dir` accepts the folder itself, one of its files, or a folder that
LeRobot's own layouts put it under (``<run>/checkpoints/last/pretrained_model``, ...), then
checks every file frtc reads (config, weights, processors and their statistics) so that a
missing, truncated or foreign file is one :class:`~frtc_data.errors.FrtcUserError` naming
it, never a traceback from deep inside LeRobot. Nothing here imports torch or LeRobot.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"
REQUIRED_FILES = (CONFIG_FILE, WEIGHTS_FILE, PREPROCESSOR_FILE, POSTPROCESSOR_FILE)
PRETRAINED_DIR = "pretrained_model"
TRAINING_STATE_DIR = "training_state"  # lerobot-train's optimizer state, beside pretrained_model
PEFT_WEIGHTS_FILE = "adapter_model.safetensors"  # what a --peft fine-tune saves instead
MIGRATE_COMMAND = "python -m lerobot.processor.migrate_policy_normalization"
# where LeRobot puts the newest export below a folder a user may name instead
NESTED_LAYOUTS = (
    PRETRAINED_DIR,  # <step>/pretrained_model
    f"last/{PRETRAINED_DIR}",  # <run>/checkpoints/last/pretrained_model from checkpoints/
    f"checkpoints/last/{PRETRAINED_DIR}",  # a LeRobot training output folder
)
SEARCH_DEPTH = 3  # levels below the given folder searched for other pretrained_model folders
FRTC_BACKENDS = {"smolvla": "SmolVLA", "pi05": "pi0.5"}
# files any one of which makes a folder a transformers tokenizer
TOKENIZER_FILES = ("tokenizer.json", "tokenizer_config.json", "tokenizer.model", "vocab.json")


def resolve_checkpoint_dir(checkpoint: Path | None, policy_type: str) -> Path:
    """The checked ``pretrained_model`` folder of a ``policy_type`` checkpoint."""
    if checkpoint is None:
        raise FrtcUserError(
            f"the {policy_type} backend needs a checkpoint: pass --checkpoint DIR "
            "(a LeRobot pretrained_model folder)"
        )
    path = find_pretrained_dir(Path(checkpoint).expanduser())
    check_required_files(path)
    check_policy_type(path, read_json(path / CONFIG_FILE), policy_type)
    check_safetensors(path / WEIGHTS_FILE, "the policy's weights")
    for name in (PREPROCESSOR_FILE, POSTPROCESSOR_FILE):
        check_processor_files(path, name)
    return path


def find_pretrained_dir(path: Path) -> Path:
    """``path`` when it holds ``config.json``, else the ``pretrained_model`` folder it names."""
    if path.is_file():
        if path.name in REQUIRED_FILES or (path.parent / CONFIG_FILE).is_file():
            return _chosen(path.parent, path)
        raise FrtcUserError(
            f"checkpoint '{path}' is a file, not a LeRobot pretrained_model folder: pass the "
            f"folder that holds {CONFIG_FILE} and {WEIGHTS_FILE}"
        )
    if not path.is_dir():
        raise FrtcUserError(
            f"checkpoint folder '{path}' does not exist: pass a local LeRobot pretrained_model "
            "folder (the model hub is not used)"
        )
    if (path / CONFIG_FILE).is_file():
        return path
    if path.name == TRAINING_STATE_DIR and (path.parent / PRETRAINED_DIR / CONFIG_FILE).is_file():
        return _chosen(path.parent / PRETRAINED_DIR, path)  # <step>/training_state's sibling
    for layout in NESTED_LAYOUTS:
        if (path / layout / CONFIG_FILE).is_file():
            return _chosen(path / layout, path)
    found = nested_pretrained_dirs(path)
    if len(found) == 1:
        return _chosen(found[0], path)
    if found:
        listed = ", ".join(str(p) for p in found[:4]) + (", ..." if len(found) > 4 else "")
        raise FrtcUserError(
            f"checkpoint folder '{path}' has no {CONFIG_FILE} but holds {len(found)} LeRobot "
            f"pretrained_model folders ({listed}): pass the one to use"
        )
    raise FrtcUserError(
        f"checkpoint folder '{path}' has no {CONFIG_FILE} and no pretrained_model folder below "
        "it: pass the LeRobot pretrained_model folder saved with its policy and processors"
    )


def lerobot_policy_type(path: Path) -> str | None:
    """The ``type`` in the config of the LeRobot checkpoint ``path`` names (the folder, one of
    its files, a layout of :data:`NESTED_LAYOUTS`, else the first ``pretrained_model`` folder
    below it), or None; quiet, never raises."""
    path = Path(path).expanduser()
    folder = path.parent if path.is_file() else path
    layouts = [folder / layout for layout in NESTED_LAYOUTS]
    if folder.name == TRAINING_STATE_DIR:
        layouts.append(folder.parent / PRETRAINED_DIR)
    for candidate in (folder, *layouts, *nested_pretrained_dirs(folder)[:1]):
        try:
            found = json.loads((candidate / CONFIG_FILE).read_text()).get("type")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            continue
        return found if isinstance(found, str) else None
    return None


def nested_pretrained_dirs(path: Path) -> list[Path]:
    """``pretrained_model`` folders with a config up to :data:`SEARCH_DEPTH` levels down."""
    found: set[Path] = set()
    for depth in range(SEARCH_DEPTH):
        pattern = "/".join(["*"] * depth + [PRETRAINED_DIR, CONFIG_FILE])
        found.update(config.parent for config in path.glob(pattern))
    return sorted(found)


def _chosen(folder: Path, given: Path) -> Path:
    """Announce that ``folder`` is used for the ``given`` path; return it."""
    print(f"note: using the LeRobot checkpoint {folder} (for {given})", file=sys.stderr)
    return folder


def check_required_files(path: Path) -> None:
    """Every file of a saved LeRobot policy is there (a PEFT adapter's folder and one saved
    before LeRobot had processor files say how to convert them)."""
    if not (path / WEIGHTS_FILE).is_file() and (path / PEFT_WEIGHTS_FILE).is_file():
        raise FrtcUserError(
            f"checkpoint folder '{path}' holds a PEFT adapter ({PEFT_WEIGHTS_FILE}, trained with "
            f"lerobot-train --peft), not the policy's full {WEIGHTS_FILE}: merge the adapter into "
            "its base policy (peft's merge_and_unload) and save_pretrained the merged policy with "
            "this folder's config and processors"
        )
    if not any((path / name).is_file() for name in (PREPROCESSOR_FILE, POSTPROCESSOR_FILE)):
        raise FrtcUserError(
            f"checkpoint folder '{path}' has no {PREPROCESSOR_FILE} or {POSTPROCESSOR_FILE}: it "
            "was saved by a LeRobot older than 0.4 (normalisation inside the model); convert it "
            f"with {MIGRATE_COMMAND} --pretrained-path {path} --output-dir NEW_DIR and pass NEW_DIR"
        )
    for name in REQUIRED_FILES:
        if not (path / name).is_file():
            raise FrtcUserError(
                f"checkpoint folder '{path}' has no {name}: pass the LeRobot pretrained_model "
                "folder saved with its policy and processors (save_pretrained writes all of "
                f"{', '.join(REQUIRED_FILES)})"
            )


def read_json(file: Path) -> dict[str, Any]:
    """A JSON object from ``file``, or a user error naming it."""
    try:
        data = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FrtcUserError(
            f"cannot read {file} ({err}): the file is corrupt; copy the checkpoint again"
        ) from err
    if not isinstance(data, dict):
        raise FrtcUserError(
            f"{file} holds a JSON {type(data).__name__}, not an object: it is not a LeRobot "
            "file; copy the checkpoint again"
        )
    return data


def check_policy_type(path: Path, config: dict[str, Any], policy_type: str) -> None:
    """The config's ``type`` is ``policy_type``; else say which backend (if any) reads it."""
    found = config.get("type")
    if found == policy_type:
        return
    if not isinstance(found, str) or not found:
        raise FrtcUserError(
            f"{path / CONFIG_FILE} names no policy 'type': it is not a LeRobot policy config "
            f"(expected type '{policy_type}')"
        )
    if found in FRTC_BACKENDS:
        fix = f"use the {found} backend (--encoder {found} / policy.backend: {found})"
    else:
        fix = f"frtc reads {' and '.join(FRTC_BACKENDS.values())} checkpoints only"
    raise FrtcUserError(f"checkpoint '{path}' holds a '{found}' policy, not '{policy_type}': {fix}")


def check_safetensors(file: Path, what: str) -> None:
    """``file`` is a readable safetensors file (its header parses)."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(file), framework="pt") as handle:
            handle.keys()
    except (SafetensorError, OSError) as err:
        raise FrtcUserError(
            f"{file} ({what}) is not a readable safetensors file ({err}): it is truncated or "
            "corrupt; copy or download the checkpoint again"
        ) from err


def check_processor_files(path: Path, name: str) -> None:
    """A processor pipeline file parses and every statistics file it names is readable."""
    pipeline = read_json(path / name)
    steps = pipeline.get("steps")
    if not isinstance(steps, list):
        raise FrtcUserError(
            f"{path / name} has no list of 'steps': it is not a LeRobot processor file; "
            "re-save the checkpoint with LeRobot 0.6.1"
        )
    for step in steps:
        state_file = step.get("state_file") if isinstance(step, dict) else None
        if not state_file:
            continue
        if not (path / state_file).is_file():
            raise FrtcUserError(
                f"checkpoint folder '{path}' has no {state_file} (the statistics {name} "
                "names): copy the whole pretrained_model folder"
            )
        check_safetensors(path / state_file, f"statistics of {name}")


def preprocessor_step(path: Path, step_name: str) -> dict[str, Any] | None:
    """The preprocessor step registered as ``step_name`` (None without one, or without a
    preprocessor file)."""
    if not (path / PREPROCESSOR_FILE).is_file():
        return None
    for step in read_json(path / PREPROCESSOR_FILE).get("steps", []):
        if isinstance(step, dict) and step.get("registry_name") == step_name:
            return step
    return None


def processor_setting(path: Path, step_name: str, key: str) -> Any:
    """``config[key]`` of the preprocessor step registered as ``step_name`` (None if absent)."""
    step = preprocessor_step(path, step_name)
    return None if step is None else (step.get("config") or {}).get(key)


def check_tokenizer_dir(folder: Path, what: str, fix: str) -> None:
    """``folder`` exists and holds a tokenizer (``what`` names it, ``fix`` ends the error)."""
    if not folder.is_dir():
        raise FrtcUserError(f"{what} folder '{folder}' does not exist: {fix}")
    if not any((folder / name).is_file() for name in TOKENIZER_FILES):
        raise FrtcUserError(
            f"{what} folder '{folder}' holds no tokenizer (none of {', '.join(TOKENIZER_FILES)})"
            f": {fix}"
        )

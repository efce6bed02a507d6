"""What a dataset's actions mean, and whether the recipe's roll-forward agrees with it.

The roll-forward ``s~ = s[g] (+) a[g..h-1]`` is only right when its mode matches the action
space of the rig that recorded the data:

==============  ========================================  ===============================
action space    meaning (units)                           roll-forward mode
==============  ========================================  ===============================
``absolute``    absolute joint targets (rad), e.g. ALOHA  ``absolute`` (+ ``scm_context``:
                leader arms; the follower lags them       the SCM sees the lag)
``delta``       joint increments (rad) or joint targets   ``delta`` (``gain`` for a servo
                relative to the measured joints           that moves part of the way)
``delta_pose``  end-effector increments, e.g. LIBERO's    ``delta_pose`` with
                OSC: normalised to [-1, 1], x 0.05 m      ``position_scale`` /
                and x 0.5 rad per unit                    ``rotation_scale``
==============  ========================================  ===============================

Where it can be known, the action space comes from the dataset: the cache manifest records
the dataset's ``robot_type`` and :data:`ROBOT_ACTION_SPACES` names the action space of the
rigs frtc knows (its presets and LIBERO). A recipe can declare it (``data.action_space``) for
any other rig; ``auto`` (the default) checks what is known and accepts the rest.
"""

from __future__ import annotations

from frtc_data.errors import FrtcUserError

ACTION_SPACES = ("absolute", "delta", "delta_pose")
# robot_type (info.json) -> action space; frtc's presets and common public datasets
ROBOT_ACTION_SPACES = {
    "aloha": "absolute",  # frtc_data/presets/aloha.yaml: leader-arm joint targets
    "frtc_sim_push": "absolute",  # presets/frtc-sim.yaml: leader joint targets
    "frtc_sim_push_relative": "delta",  # presets/frtc-sim-relative.yaml: targets - joints
    "frtc_sim_push_slide": "delta",  # presets/frtc-sim-slide.yaml: the same, a sliding puck
    "libero": "delta_pose",  # LIBERO's OSC_POSE: normalised end-effector deltas
}
# the roll-forward mode that fits each action space
MODE_OF = {"absolute": "absolute", "delta": "delta", "delta_pose": "delta_pose"}


def dataset_action_space(robot_type: str | None, declared: str = "auto") -> str | None:
    """The action space of the data: ``declared`` unless ``auto``, else known from
    ``robot_type`` (None: unknown)."""
    if declared != "auto":
        if declared not in ACTION_SPACES:
            raise FrtcUserError(
                f"data.action_space '{declared}' is not one of auto, {', '.join(ACTION_SPACES)}"
            )
        return declared
    return ROBOT_ACTION_SPACES.get((robot_type or "").lower())


def check_rollforward(robot_type: str | None, declared: str, mode: str) -> None:
    """Refuse a roll-forward ``mode`` that does not fit the dataset's action space."""
    space = dataset_action_space(robot_type, declared)
    if space is None or MODE_OF[space] == mode:
        return
    source = (
        f"data.action_space is {declared}"
        if declared != "auto"
        else f"the dataset's robot_type '{robot_type}' records {space} actions"
    )
    raise FrtcUserError(
        f"{source} but adapter.rollforward.mode is {mode}: set adapter.rollforward.mode="
        f"{MODE_OF[space]} (docs/vla_backends.md, 'Action spaces'), or declare the data's "
        "action space with data.action_space"
    )

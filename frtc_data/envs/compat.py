"""MetaWorld 3.0 on MuJoCo 4: the one incompatibility, fixed in frtc's process (decision D-MW1).

MuJoCo 4 widened ``mjModel.eq_data`` rows from 11 to 12 values (``mjNEQDATA``): the new
``eq_data[11]`` marks a body weld whose relative pose ``mj_setConst`` recomputes. MetaWorld
3.0.0's ``SawyerMocapBase.reset_mocap_welds`` assigns an 11-value row to every weld, which
MuJoCo 4 refuses, so every MetaWorld env fails at construction (MT1 builds one too).

:func:`ensure_metaworld_compat` replaces that one method on MetaWorld's base class, in this
process only, with one that writes the same 11 values and ``0`` in the 12th (the relative pose
is set directly, as MuJoCo 3 did). It does nothing when the rows are 11 wide (MuJoCo 3), and it
never edits an installed file. Call it before building any MetaWorld env (frtc's MetaWorld
wrapper does); worker processes call it again when they import the wrapper.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.sim.gl import import_mujoco

mujoco = import_mujoco()

WELD_ROW = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0)
"""MetaWorld's mocap weld: anchor [3], relative position [3], quaternion [4], torque scale."""
_PATCHED = "_frtc_mujoco4_welds"


def reset_mocap_welds(env: Any) -> None:
    """MetaWorld's weld reset for any ``eq_data`` width (11 on MuJoCo 3, 12 on MuJoCo 4)."""
    model = env.model
    if model.nmocap == 0 or model.eq_data is None:
        return
    row = np.zeros(model.eq_data.shape[1])
    row[: len(WELD_ROW)] = WELD_ROW  # eq_data[11] = 0 on MuJoCo 4: keep the pose given here
    for i in range(model.eq_data.shape[0]):
        if model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
            model.eq_data[i] = row


def needs_weld_fix() -> bool:
    """True when this MuJoCo's equality rows are wider than MetaWorld 3.0 writes."""
    return int(getattr(mujoco, "mjNEQDATA", len(WELD_ROW))) != len(WELD_ROW)


def ensure_metaworld_compat() -> Any:
    """Import ``metaworld`` and make it construct on this MuJoCo; returns the module.

    Raises a one-line :class:`FrtcUserError` when MetaWorld is not installed.
    """
    try:
        import metaworld
        from metaworld import sawyer_xyz_env
    except ImportError as err:
        raise FrtcUserError(
            f"MetaWorld is not installed ({err}); install it with `pip install frtc[metaworld]` "
            "(metaworld==3.0.0, next to mujoco 4.0.1)"
        ) from err
    base = sawyer_xyz_env.SawyerMocapBase
    if needs_weld_fix() and not getattr(base, _PATCHED, False):
        setattr(base, "reset_mocap_welds", reset_mocap_welds)  # noqa: B010  # this process only
        setattr(base, _PATCHED, True)
    return metaworld

"""Which frozen encoder produced a set of latents, and whether two encoders are the same one.

An :class:`EncoderIdentity` is recorded in every latent cache manifest and in every adapter
trained on such a cache. Latents are only interchangeable between encoders with the same name,
the same vision config and the same weights digest. The compute dtype (``config["dtype"]``,
float32 or bfloat16) is *not* part of the match: it changes latents by rounding only, and a
cache is routinely written in bfloat16 on a GPU for a policy that trains or serves in float32.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

# config keys that say how an encoder computes, not which encoder it is
COMPUTE_KEYS = ("dtype",)


@dataclass
class EncoderIdentity:
    """Which frozen encoder produced the latents."""

    name: str  # registry name, e.g. "pixels", "demo", "smolvla", "pi05"
    config: dict[str, Any]  # the encoder's JSON-able construction config
    weights_sha256: str  # digest of the weights ("" for weight-free encoders)

    def to_json(self) -> dict[str, Any]:
        """JSON-able dict (the input of :meth:`from_json`)."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EncoderIdentity:
        """Inverse of :meth:`to_json`."""
        return cls(
            name=str(data["name"]),
            config=dict(data.get("config", {})),
            weights_sha256=str(data.get("weights_sha256", "")),
        )

    def describe(self) -> str:
        """A short human label: ``smolvla (weights 3f2a9c1b…)``."""
        digest = self.weights_sha256[:8] + "…" if self.weights_sha256 else "no weights"
        return f"{self.name} ({digest})"


def identity_differences(a: EncoderIdentity, b: EncoderIdentity) -> list[str]:
    """What makes ``a`` and ``b`` different encoders: a subset of ``name``, ``config`` (with
    the config keys that differ, ``config (camera_rename)``), ``weights_sha256`` (empty when
    their latents are interchangeable)."""
    one, two = a.to_json(), b.to_json()
    for side in (one, two):
        side["config"] = {k: v for k, v in side["config"].items() if k not in COMPUTE_KEYS}
    out = []
    for key in ("name", "config", "weights_sha256"):
        if one[key] == two[key]:
            continue
        if key == "config":
            keys = sorted(set(one[key]) | set(two[key]))
            changed = [k for k in keys if one[key].get(k) != two[key].get(k)]
            key = f"config ({', '.join(changed)})"
        out.append(key)
    return out


def mismatch_message(
    mine: str, mine_id: EncoderIdentity, theirs: str, theirs_id: EncoderIdentity, fix: str
) -> str | None:
    """One error line naming both encoders, or None when they match.

    ``mine``/``theirs`` say where each identity comes from (``"latent cache X"``).
    """
    differs = identity_differences(mine_id, theirs_id)
    if not differs:
        return None
    return (
        f"{mine} was made with encoder {mine_id.describe()} but {theirs} uses encoder "
        f"{theirs_id.describe()} (they differ in {', '.join(differs)}): {fix}"
    )

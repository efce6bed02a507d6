"""Run logs: JSONL rows, TensorBoard scalars and a tqdm bar (rank 0 only)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from tqdm import tqdm

TRAIN_LOG = "train.jsonl"
EVAL_LOG = "eval.jsonl"
TB_DIR = "tensorboard"


def _clean(value: Any) -> Any:
    """JSON-safe scalars (NaN/inf become null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class RunLogger:
    """Append metrics to ``train.jsonl`` / ``eval.jsonl`` and TensorBoard under ``folder``.

    With ``enabled=False`` (ranks other than 0) every call is a no-op.
    """

    def __init__(
        self, folder: Path, *, total: int, start: int, enabled: bool, progress: bool
    ) -> None:
        self.enabled = enabled
        self.folder = folder
        self._tb: Any = None
        self._bar: tqdm | None = None
        if not enabled:
            return
        folder.mkdir(parents=True, exist_ok=True)
        for name in (TRAIN_LOG, EVAL_LOG):
            keep_rows_until(folder / name, start)
        from torch.utils.tensorboard import SummaryWriter

        self._tb = SummaryWriter(str(folder / TB_DIR), purge_step=start + 1 if start else None)
        if progress:
            self._bar = tqdm(total=total, initial=start, desc="frtc-train", unit="step",
                             dynamic_ncols=True)  # fmt: skip

    def _append(self, name: str, row: dict[str, Any]) -> None:
        with (self.folder / name).open("a") as out:
            out.write(json.dumps({k: _clean(v) for k, v in row.items()}) + "\n")

    def advance(self, steps: int = 1) -> None:
        """Move the progress bar."""
        if self._bar is not None:
            self._bar.update(steps)

    def train(self, step: int, values: dict[str, float]) -> None:
        """One training row (loss terms, lr, it/s, data-wait share) at ``step``."""
        if not self.enabled:
            return
        self._append(TRAIN_LOG, {"step": step, **values})
        for key, value in values.items():
            self._tb.add_scalar(f"train/{key}", value, step)
        if self._bar is not None:
            shown = {k: f"{v:.4g}" for k, v in values.items() if k not in ("it_s", "time_s")}
            if "data_wait" in values:
                shown["data_wait"] = f"{100 * values['data_wait']:.0f}%"
            self._bar.set_postfix(shown, refresh=False)

    def evaluation(self, step: int, rows: list[dict[str, Any]]) -> None:
        """Held-out rows; numeric fields also go to TensorBoard as ``eval/<field>/<group>``."""
        if not self.enabled or not rows:
            return
        for row in rows:
            self._append(EVAL_LOG, {"step": step, **row})
            group = "/".join(f"{k}{v}" for k, v in row.items() if isinstance(v, str | int)
                             and not isinstance(v, bool) and k in ("delay", "camera"))  # fmt: skip
            for key, value in row.items():
                if isinstance(value, float):
                    self._tb.add_scalar(f"eval/{key}/{group or 'all'}", value, step)
        if self._bar is not None:
            self._bar.write(f"step {step}: " + _eval_line(rows))

    def message(self, text: str) -> None:
        """A line above the progress bar (or on stdout)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(text)
        else:
            print(text, flush=True)

    def close(self) -> None:
        """Flush and close TensorBoard and the bar."""
        if self._tb is not None:
            self._tb.close()
        if self._bar is not None:
            self._bar.close()


def keep_rows_until(path: Path, step: int) -> None:
    """Drop the rows of JSONL log ``path`` after ``step`` (and torn lines): a run that restarts
    from a checkpoint, or afresh, logs those steps again."""
    if not path.is_file():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # the last line of a run killed mid-write
        if isinstance(row, dict) and isinstance(row.get("step"), int) and row["step"] <= step:
            kept.append(line + "\n")
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(kept))
    tmp.replace(path)


def _eval_line(rows: list[dict[str, Any]]) -> str:
    """A one-line summary of the overall evaluation row."""
    overall = next((r for r in rows if r.get("delay") == "all"), rows[-1])
    return ", ".join(f"{k}={v:.4g}" for k, v in overall.items() if isinstance(v, float))

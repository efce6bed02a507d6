"""The trainer: setup / train / save / cleanup around one task (any recipe kind)."""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from torch import nn

from frtc_data.errors import FrtcUserError
from frtc_data.locks import FolderLock, LockHeldError
from frtc_train.recipe.loader import RECIPE_HEADER, RESOLVED_FILE, recipe_to_data, save_recipe
from frtc_train.recipe.schema import Recipe
from frtc_train.trainer import checkpoint, distributed
from frtc_train.trainer.logs import EVAL_LOG, TRAIN_LOG, RunLogger
from frtc_train.trainer.optim import build_optimizer, lr_at, set_lr
from frtc_train.trainer.task import Batch, Task, TaskContext, build_task, to_device

CHECKPOINT_DIR = "checkpoints"
SUPERSEDED_DIR = "superseded"  # checkpoints (and logs) of a branch left by a resume
EXPORT_DIR = "model"
LOCK_FILE = ".frtc-train.lock"  # held by rank 0 while a run trains in its output_dir
RESUME_IGNORED = ("resume", "device", "train.steps", "train.stop_at", "train.progress",
                  "train.num_workers", "train.log_every", "train.eval_every",
                  "train.checkpoint_every", "train.keep_checkpoints")  # fmt: skip
# Recipe keys a checkpoint cannot take although its tensors would still load: the weights and
# normalisation buffers were learnt for the roll-forward's targets, so a resume with another one
# would export a model whose config says what it was not trained as. (The camera order is
# checked by the adapter task on the resolved keys: the recipe's names may be short or null.)
RESUME_FIXED = ("adapter.rollforward",)


def train_step(
    forward: nn.Module,
    task: Task,
    batch: Batch,
    step: int,
    optimizer: torch.optim.Optimizer,
    *,
    grad_clip: float,
    autocast: contextlib.AbstractContextManager[Any],
) -> dict[str, torch.Tensor]:
    """One optimisation step; returns the detached loss terms (and ``grad_norm``)."""
    optimizer.zero_grad(set_to_none=True)
    with autocast:
        terms = task.loss(forward, batch, step)
    terms["loss"].backward()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if grad_clip > 0:
        terms["grad_norm"] = torch.nn.utils.clip_grad_norm_(params, grad_clip)
    optimizer.step()
    return {k: v.detach().float() for k, v in terms.items()}


def check_finite_loss(values: dict[str, float], step: int, checkpoints: Path) -> None:
    """Stop a run whose logged loss is NaN or infinite (the same on every rank), before it
    checkpoints or exports weights that are not finite."""
    loss = values.get("loss", 0.0)
    if np.isfinite(loss):
        return
    bad = [k for k, v in values.items() if isinstance(v, float) and not np.isfinite(v)]
    last = checkpoint.latest_checkpoint(checkpoints)
    kept = f"the newest checkpoint is {last.name}" if last else "no checkpoint was written"
    raise FrtcUserError(
        f"training diverged: the loss is {loss} at step {step} (not finite: {', '.join(bad)}); "
        f"{kept}. Check the cache's state and action for NaN (frtc-data cache-info) or lower "
        "optim.lr"
    )


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(_flatten(value, path + "."))
        else:
            out[path] = value
    return out


def changed_keys(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Dotted recipe keys whose values differ (ignoring those resume may change)."""
    a, b = _flatten(old), _flatten(new)
    keys = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    return [k for k in keys if k not in RESUME_IGNORED]


def fixed_changes(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The :data:`RESUME_FIXED` keys (and their sub-keys) that differ between the checkpoint's
    recipe ``old`` and ``new``."""
    a, b = _flatten(old), _flatten(new)
    fixed = sorted(
        key for key in a.keys() | b.keys()
        if any(key == f or key.startswith(f + ".") for f in RESUME_FIXED)
    )  # fmt: skip
    return [key for key in fixed if a.get(key) != b.get(key)]


class Window:
    """Timing and loss sums between two log rows.

    The loss sums (and their step counts) are part of a checkpoint written between two rows
    (:meth:`state`, :meth:`restore`): a resumed run's next row then averages the same steps as
    an uninterrupted run's. Timing (``it_s``, ``data_wait``) covers this process's steps only.
    """

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.steps = 0  # steps timed by this process
        self.data_s = 0.0
        self.sums: dict[str, torch.Tensor] = {}
        self.counts: dict[str, int] = {}  # steps in each sum (with those carried over)

    def add(self, terms: dict[str, torch.Tensor], data_s: float) -> None:
        """Account one step."""
        self.steps += 1
        self.data_s += data_s
        for key, value in terms.items():
            self.sums[key] = self.sums[key] + value if key in self.sums else value.clone()
            self.counts[key] = self.counts.get(key, 0) + 1

    def summary(self) -> dict[str, float]:
        """Mean loss terms, it/s and the share of wall time spent waiting for data."""
        wall = max(time.perf_counter() - self.start, 1e-9)
        out = {k: float(v) / self.counts[k] for k, v in self.sums.items()}
        out.update(it_s=self.steps / wall, data_wait=self.data_s / wall)
        return out

    def state(self) -> dict[str, torch.Tensor]:
        """The loss sums and their step counts as CPU tensors (``sum.<term>``, ``count.<term>``)."""
        out = {f"sum.{k}": v.detach().cpu().contiguous() for k, v in self.sums.items()}
        out.update({f"count.{k}": torch.tensor(n, dtype=torch.int64)
                    for k, n in self.counts.items()})  # fmt: skip
        return out

    @classmethod
    def restore(cls, state: dict[str, torch.Tensor], device: torch.device) -> Window:
        """A window continuing the sums of :meth:`state` (an empty one for an empty state)."""
        window = cls()
        for key, value in state.items():
            if key.startswith("sum.") and f"count.{key[4:]}" in state:
                window.sums[key[4:]] = value.to(device)
                window.counts[key[4:]] = int(state[f"count.{key[4:]}"])
        return window


class Trainer:
    """Trains the task of a recipe; single process or one rank of a torchrun job."""

    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
        self.out = Path(recipe.output_dir)
        self.ckpt_root = self.out / CHECKPOINT_DIR
        self.info = distributed.from_environment()
        self.step = 0
        self.device = torch.device("cpu")
        self.task: Task | None = None
        self.logger: RunLogger | None = None
        self.window = Window()  # the loss sums since the last log row (resume: the checkpoint's)
        self.lock: RunLock | None = None

    # -- setup ---------------------------------------------------------------------------
    def setup(self) -> None:
        """Process group, device, task, optimiser, resume, logs."""
        r, info = self.recipe, self.info
        check_output_dir(self.out)  # before anything is written
        if info.is_main:  # one run at a time per output_dir (before reading its checkpoints)
            self.lock = RunLock(self.out)
        # Denormal floats (tiny gate weights after a few hundred steps) make CPU kernels up to
        # 6x slower; flush them to zero while training (restored in cleanup). NumPy computes
        # (and caches) its float limits on first use and warns when subnormals read as zero:
        # compute them before flushing.
        cache_numpy_float_limits()
        torch.set_flush_denormal(True)
        self.device = distributed.resolve_device(r.device, info)
        distributed.init(info, self.device)
        if r.train.batch_size % info.world_size:
            raise FrtcUserError(
                f"train.batch_size {r.train.batch_size} does not split evenly across "
                f"{info.world_size} ranks; make it a multiple of the number of processes"
            )
        if info.is_main:
            checkpoint.restore_replaced(self.ckpt_root)
        distributed.barrier(info)
        resume_from = self._resume_target()
        torch.manual_seed(r.seed)
        context = TaskContext(
            device=self.device, rank=info.rank, world_size=info.world_size, seed=r.seed,
            batch_size=r.train.batch_size // info.world_size,
            num_workers=r.train.num_workers, output_dir=self.out,
        )  # fmt: skip
        self.task = build_task(r.kind, r.task, context)
        self.model = self.task.model.to(self.device)
        if not any(p.requires_grad for p in self.model.parameters()):
            raise FrtcUserError(
                f"the {r.kind} recipe has nothing to train (no trainable parameters); switch a "
                "module on (e.g. adapter.scm=true)"
            )
        self.optimizer = build_optimizer(self.model.parameters(), r.optim)
        if resume_from is not None:
            self._resume(resume_from)
        if info.is_main:
            checkpoint.remove_partial(self.ckpt_root)
            if resume_from is not None:
                self._set_aside_later(resume_from)
            save_recipe(r, self.out)
        self.forward = distributed.wrap(self.model, info, self.device)
        self.logger = RunLogger(self.out, total=self._stop(), start=self.step,
                                enabled=info.is_main, progress=r.train.progress)  # fmt: skip
        if resume_from is not None:
            self.logger.message(f"resumed from {resume_from} at step {self.step}")
        if self.step >= self._stop():
            limit = "train.steps" if self._stop() == r.train.steps else "train.stop_at"
            self.logger.message(
                f"nothing to train: the run is already at step {self.step} ({limit} "
                f"{self._stop()}); raise {limit} to train on"
            )

    def _resume_target(self) -> Path | None:
        """The checkpoint to continue from, or None to start fresh (checked before the task
        is built: the world size and the step against ``train.steps``)."""
        mode, steps = self.recipe.resume, self.recipe.train.steps
        if mode == "auto":
            target = checkpoint.latest_checkpoint(self.ckpt_root)
        elif mode == "never":
            if checkpoint.list_checkpoints(self.ckpt_root):
                raise FrtcUserError(
                    f"{self.out} already holds checkpoints; set resume=auto to continue it or "
                    "choose another output_dir"
                )
            target = None
        else:
            target = checkpoint_folder(Path(mode), self.out)
        if target is not None:
            checkpoint.check_kind(target, self.recipe.kind)  # e.g. a policy recipe, adapter run
            checkpoint.check_resumable(target, self.info, steps)
        return target

    def _resume(self, folder: Path) -> None:
        assert self.task is not None
        saved = checkpoint.read_state(folder).get("recipe", {})
        changed = changed_keys(saved, recipe_to_data(self.recipe))
        fixed = fixed_changes(saved, recipe_to_data(self.recipe))
        if fixed:
            was, now = _flatten(saved), _flatten(recipe_to_data(self.recipe))
            learnt = "; ".join(f"{k} {was.get(k)!r}, not {now.get(k)!r}" for k in fixed)
            raise checkpoint.recipe_mismatch(folder, f"its weights were learnt for {learnt}", ())
        state = checkpoint.load_checkpoint(
            folder, model=self.model, optimizer=self.optimizer, task=self.task,
            info=self.info, device=self.device, changed=changed,
        )  # fmt: skip
        self.step = int(state["step"])
        self.window = Window.restore(state["window"], self.device)
        if changed and self.info.is_main:
            print(f"frtc-train: note: the recipe changed since {folder.name}: {', '.join(changed)}")

    def _set_aside_later(self, resumed: Path) -> None:
        """Move the checkpoints after the resumed step (a branch this run leaves) out of
        ``checkpoints/``, with a copy of that branch's logs and recipe, and say where.

        The logs are cut back to the resumed step, so those checkpoints no longer match them:
        left in place, pruning could keep them over this run's own and ``resume: auto`` would
        continue from them.
        """
        stamp = time.strftime("%Y%m%d-%H%M%S")
        dest = self.out / SUPERSEDED_DIR / f"after_step_{self.step:08d}-{stamp}"
        suffix = 1
        while dest.exists():
            suffix += 1
            dest = dest.with_name(f"after_step_{self.step:08d}-{stamp}-{suffix}")
        moved = checkpoint.move_later(self.ckpt_root, self.step, dest / CHECKPOINT_DIR)
        if not moved:
            return
        for name in (TRAIN_LOG, EVAL_LOG, RESOLVED_FILE):  # before this run rewrites them
            if (self.out / name).is_file():
                shutil.copy2(self.out / name, dest / name)
        print(
            f"frtc-train: note: resuming from {resumed} at step {self.step} starts a new "
            f"branch; the later checkpoints {', '.join(moved)} no longer match the logs and "
            f"were moved, with that branch's logs and recipe, to {dest} (nothing was deleted: "
            f"remove that folder when you no longer need it, or train with output_dir={dest} "
            "to continue that branch)",
            flush=True,
        )

    def _stop(self) -> int:
        train = self.recipe.train
        return min(train.stop_at or train.steps, train.steps)

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        precision = self.recipe.precision
        if precision == "auto":
            precision = "bf16" if self.device.type == "cuda" else "fp32"
        if precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    # -- train ---------------------------------------------------------------------------
    def train(self) -> None:
        """Run steps ``self.step .. stop``, logging, evaluating and checkpointing."""
        assert self.task is not None and self.logger is not None
        train, stop = self.recipe.train, self._stop()
        batches: Iterator[Batch] = iter(self.task.batches(self.step))
        saved, evaluated = self.step, self.step
        self.window = Window.restore(self.window.state(), self.device)  # restart its clock
        self.model.train()
        while self.step < stop:
            t0 = time.perf_counter()
            batch = to_device(next(batches), self.device)
            data_s = time.perf_counter() - t0
            set_lr(self.optimizer, lr_at(self.step, train.steps, self.recipe.optim))
            terms = train_step(self.forward, self.task, batch, self.step, self.optimizer,
                               grad_clip=train.grad_clip, autocast=self._autocast())  # fmt: skip
            self.step += 1
            self.window.add(terms, data_s)
            self.logger.advance()
            if self.step % train.log_every == 0 or self.step == stop:
                self._log(self.window)
                self.window = Window()
            if train.eval_every and self.step % train.eval_every == 0:
                self.evaluate()
                evaluated = self.step
            if self.step % train.checkpoint_every == 0 and self.step < stop:
                self.save()
                saved = self.step
        if train.eval_every and evaluated != self.step:
            self.evaluate()
        if saved != self.step or not checkpoint.list_checkpoints(self.ckpt_root):
            self.save()
        self.export()

    def _log(self, window: Window) -> None:
        assert self.logger is not None
        values = distributed.mean_over_ranks(window.summary(), self.info, self.device)
        values["lr"] = float(self.optimizer.param_groups[0]["lr"])
        self.logger.train(self.step, values)
        check_finite_loss(values, self.step, self.ckpt_root)

    def evaluate(self) -> None:
        """Held-out evaluation on rank 0 (the others wait)."""
        assert self.task is not None and self.logger is not None
        if self.info.is_main:
            self.model.eval()
            with self._autocast():
                rows = self.task.evaluate(self.step)
            self.model.train()
            self.logger.evaluation(self.step, rows)
        distributed.barrier(self.info)

    # -- save ----------------------------------------------------------------------------
    def save(self) -> Path:
        """Checkpoint the current step atomically and prune old checkpoints."""
        assert self.task is not None
        extra = {"recipe": recipe_to_data(self.recipe), "total_steps": self.recipe.train.steps}
        try:
            folder = checkpoint.save_checkpoint(
                self.ckpt_root, self.step, model=self.model, optimizer=self.optimizer,
                task=self.task, info=self.info, device=self.device, extra=extra,
                window=self.window.state(),
            )  # fmt: skip
        except SafetensorError as err:  # safetensors names no file: say which write failed
            raise write_failure(self.out, f"checkpoint step_{self.step:08d}", err) from err
        if self.info.is_main:
            checkpoint.prune(self.ckpt_root, self.recipe.train.keep_checkpoints)
        return folder

    def export(self) -> Path:
        """Write the final user-loadable model to ``output_dir/model`` (rank 0)."""
        assert self.task is not None
        final = self.out / EXPORT_DIR
        if self.info.is_main:
            tmp = self.out / (EXPORT_DIR + ".tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            try:
                self.task.export(tmp)
            except BaseException as err:  # the previous export stays; no half-written one
                shutil.rmtree(tmp, ignore_errors=True)
                if isinstance(err, SafetensorError):
                    raise write_failure(self.out, f"the export {final}", err) from err
                raise
            shutil.rmtree(final, ignore_errors=True)
            tmp.replace(final)
            assert self.logger is not None
            self.logger.message(f"step {self.step}: model exported to {final}")
        distributed.barrier(self.info)
        return final

    # -- cleanup -------------------------------------------------------------------------
    def cleanup(self) -> None:
        """Close logs, data workers and the process group."""
        if self.logger is not None:
            self.logger.close()
        if self.task is not None:
            self.task.close()
        distributed.cleanup(self.info)
        torch.set_flush_denormal(False)
        if self.lock is not None:
            self.lock.release()


def checkpoint_folder(path: Path, out: Path) -> Path:
    """``resume=PATH``: a checkpoint folder as given, or relative to the run folder ``out``."""
    path = path.expanduser()
    if not path.is_absolute() and not path.exists() and (out / path).exists():
        return out / path
    return path


def is_run_folder(folder: Path) -> bool:
    """Whether ``folder`` is a frtc-train run: its resolved recipe or its checkpoints."""
    recipe = folder / RESOLVED_FILE
    if (folder / CHECKPOINT_DIR).is_dir() or recipe.with_suffix(".yaml.tmp").is_file():
        return True  # (the temp file: a run killed while it wrote its recipe)
    return recipe.is_file() and recipe.read_text(errors="replace").startswith(RECIPE_HEADER)


def check_output_dir(out: Path) -> None:
    """Refuse an ``output_dir`` that is a file, or a folder holding files of something other
    than a frtc-train run (the trainer would write into it and replace its ``model/``)."""
    if out.exists() and not out.is_dir():
        raise FrtcUserError(f"output_dir {out} is a file; name a folder for the run")
    if not out.is_dir() or is_run_folder(out):
        return
    entries = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    if entries:
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise FrtcUserError(
            f"output_dir {out} holds files that are not a frtc-train run ({shown}); "
            "choose a new or empty folder"
        )


class RunLock:
    """Exclusive lock on ``output_dir`` (``flock`` of its ``.frtc-train.lock``) while a run lasts.

    A second run into the same folder is refused instead of writing checkpoints and logs over
    the first one's. The OS drops the lock when the process ends, however it ends (a SIGKILLed
    run does not leave the folder locked). A folder that this run created and that holds only
    the lock when it ends (a run refused during setup) is removed again.
    """

    def __init__(self, out: Path) -> None:
        self.out, self.created = out, not out.exists()
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / LOCK_FILE
        try:
            self._lock: FolderLock | None = FolderLock(self.path)
        except LockHeldError as busy:
            raise FrtcUserError(
                f"output_dir {out} is in use by another frtc-train run ({busy.holder}); wait for "
                "it to end or stop it, then run this command again (resume: auto continues it), "
                "or choose another output_dir"
            ) from None

    def release(self) -> None:
        """Unlock and remove the lock file (and the folder this run created if it holds nothing
        but the lock): a run that ended leaves only its outputs."""
        if self._lock is None:
            return
        empty = self.created and [p.name for p in self.out.iterdir()] == [LOCK_FILE]
        self._lock.release(remove=True)  # removed while still locked: a new run is refused
        self._lock = None
        if empty:
            with contextlib.suppress(OSError):
                self.out.rmdir()


def cache_numpy_float_limits() -> None:
    """Have NumPy compute its float limits now, while subnormals are still representable."""
    for dtype in (np.float16, np.float32, np.float64):
        _ = np.finfo(dtype).smallest_subnormal


def write_failure(out: Path, what: str, err: Exception) -> FrtcUserError:
    """The one-line error of a write into run folder ``out`` that failed (a read-only folder, a
    full disk): what, why, and that the same command resumes once the folder takes writes."""
    last = checkpoint.latest_checkpoint(out / CHECKPOINT_DIR)
    resumes = f"resumes from {last.name}" if last else "starts again"
    why = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
    return FrtcUserError(
        f"cannot write {what} ({why}): make output_dir {out} writable or free space on its "
        f"disk, then run the same command again (it {resumes}), or choose another output_dir"
    )


def run(recipe: Recipe) -> Path:
    """Train ``recipe`` to its end (or ``train.stop_at``); return the output folder."""
    trainer = Trainer(recipe)
    try:
        trainer.setup()
        trainer.train()
    except OSError as err:  # a write into the run folder failed: one line, not a traceback
        name = Path(os.fsdecode(err.filename)) if err.filename is not None else None
        out = trainer.out.absolute()
        if name is None or not (name.absolute() == out or out in name.absolute().parents):
            raise
        raise write_failure(trainer.out, str(name), err) from err
    finally:
        trainer.cleanup()
    return trainer.out

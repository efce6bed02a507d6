"""Benchmark what ``L_policy`` costs an adapter training step with a SmolVLA / pi0.5 policy.

Every step here is the trainer's: the adapter's forward, ``adapter_loss`` (``L_state`` +
``L_obs`` [+ ``L_policy``: a no-grad teacher ``velocity`` and a student ``velocity`` that is
differentiated through the frozen VLM prefix and action expert into ``z_hat`` / ``s_hat``],
backward and an Adam step. Memory is the bytes autograd saves for backward (each storage once,
frozen weights excluded): the activation memory a GPU holds at the step's peak, measured the same
on any device. With CUDA the allocator's peak is reported too.

1. ``tiny_<backend>``: the tiny test checkpoints (``frtc_train.testing.tiny_vla``), batch 8:
   step time and saved bytes with ``L_policy`` on, as ratios over the same step with it off
   (same process, same batches).
2. ``real_<backend>`` (skipped with ``--quick``): the real widths, token counts and chunk
   (SmolVLA: SmolVLM2-500M text 960 wide, 3 cameras x 64 tokens, chunk 50; pi0.5: Gemma 2B 2048
   wide + Gemma 300M expert, 3 cameras x 256 tokens, 200 prompt tokens, chunk 50) cut to 1 and 2
   layers, batch 1, float32 on the CPU. The difference of the two depths is one layer (VLM layer
   + expert layer); saved bytes, FLOPs (``torch.utils.flop_counter``) and parameters extrapolate
   linearly to the real depth (16 / 18) and batch 32. The vision tower is not in the step (the
   cache holds its latents), so it is built tiny; the real vocabularies' embeddings are added.
   ``options`` in the figures is the arithmetic for a 24 GB GPU; see docs/vla_backends.md.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from benchmarks.run import is_quick
from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter
from frtc_train.adapter.losses import LossWeights, adapter_loss
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_pi05, build_tiny_smolvla

GIB = 1024**3
TINY_BATCH, REAL_BATCH, GPU_GIB = 8, 32, 24.0
CAMERAS_3 = (*DEFAULT_CAMERAS, "observation.images.side")
# The real models: depth, widths (prefix = VLM, suffix = expert), vocabulary, tokens per sample.
REAL = {
    "smolvla": {"depth": 16, "vlm": 960, "expert": 720, "vocab": 49280, "grid": 8, "dim": 960,
                "prompt": 48 + 1, "kv": 5 * 64},
    "pi05": {"depth": 18, "vlm": 2048, "expert": 1024, "vocab": 257152, "grid": 16, "dim": 2048,
             "prompt": 200, "kv": 1 * 256},
}  # fmt: skip
ENCODER_PARTS = ("vision", "multi_modal_projector", "connector")  # not in the step: cached


def pi05_spec(depth: int) -> dict[str, Any]:
    """pi0.5 at the real Gemma widths cut to ``depth`` layers; tiny vision, 224 px / 14 px."""
    vision = {"hidden_size": 16, "intermediate_size": 32, "num_hidden_layers": 1,
              "num_attention_heads": 2, "patch_size": 14}  # fmt: skip
    gemma = {
        "gemma_2b": {"width": 2048, "depth": depth, "mlp_dim": 16384, "num_heads": 8,
                     "num_kv_heads": 1, "head_dim": 256},
        "gemma_300m": {"width": 1024, "depth": depth, "mlp_dim": 4096, "num_heads": 8,
                       "num_kv_heads": 1, "head_dim": 256},
    }  # fmt: skip
    return {"kind": "pi05", "vocab_size": 0, "vision": vision, "gemma": gemma}


def build(name: str, folder: Path, depth: int | None) -> Any:
    """The frozen backend: tiny (``depth=None``) or real widths at ``depth`` layers."""
    if name == "smolvla" and depth is None:
        path = build_tiny_smolvla(folder, jitter=0.0)
    elif name == "smolvla":
        path = build_tiny_smolvla(
            folder, cameras=CAMERAS_3, chunk_size=50,
            vlm_shape="smolvlm2-500m", text_layers=depth, tokenizer_max_length=48, jitter=0.0,
        )  # fmt: skip
    elif depth is None:
        path = build_tiny_pi05(folder, jitter=0.0)
    else:
        path = build_tiny_pi05(
            folder, cameras=CAMERAS_3, chunk_size=50,
            spec=pi05_spec(depth), image_size=224, tokenizer_max_length=200, jitter=0.0,
        )  # fmt: skip
    backend = build_policy(name, path, device="cpu", task="pick up the cube")
    if name == "pi05":
        backend = TextState(backend)
    return backend


class TextState:
    """pi0.5 reads its state as text tokens: no gradient can reach it, so detach it.

    LeRobot's pi0.5 processor converts the state to numpy, which a tensor that requires
    grad refuses (issue 11); the fixed trainer detaches it the same way.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def velocity(self, x_tau: Any, tau: Any, latents: Any, state: torch.Tensor, **kw: Any) -> Any:
        return self.inner.velocity(x_tau, tau, latents, state.detach(), **kw)


def make_adapter(backend: Any, grid: int, dim: int, real: bool) -> FutureRTCAdapter:
    """An untrained adapter for ``backend``'s cameras (the shipped recipes' widths if ``real``)."""
    widths = (
        {"hidden": 256, "motion_dim": 128, "motion_layers": 2, "motion_heads": 4,
         "synth_dim": 128, "fuse_blocks": 2, "scm_hidden": 256, "scm_layers": 3}
        if real else
        {"hidden": 16, "motion_dim": 16, "motion_layers": 1, "motion_heads": 2, "synth_dim": 8,
         "fuse_blocks": 1, "scm_hidden": 16}
    )  # fmt: skip
    s, a = backend.state_dim, backend.action_dim
    config = AdapterConfig(
        cameras=[CameraLayout(key=c, grid=[grid, grid], dim=dim) for c in backend.cameras],
        state_dim=s, action_dim=a, d_max=20 if real else 8,
        rollforward={"mode": "absolute", "state_dims": list(range(min(s, a)))}, **widths,
    )  # fmt: skip
    return FutureRTCAdapter(config)


def make_batch(adapter: FutureRTCAdapter, backend: Any, batch: int, seed: int) -> dict[str, Any]:
    """A sampler-shaped batch of random tuples (latents ``[B, T, D]`` per camera)."""
    gen = torch.Generator().manual_seed(seed)
    cfg = adapter.config
    tokens = {c.key: (c.grid[0] * c.grid[1], c.dim) for c in cfg.cameras}

    def latents() -> dict[str, torch.Tensor]:
        return {k: torch.randn(batch, t, d, generator=gen) for k, (t, d) in tokens.items()}

    delay = torch.randint(1, cfg.d_max + 1, (batch,), generator=gen)
    return {
        "z_stale": latents(), "z_init": latents(), "z_future": latents(),
        "s_stale": torch.randn(batch, cfg.state_dim, generator=gen),
        "s_future": torch.randn(batch, cfg.state_dim, generator=gen),
        "actions_committed": torch.randn(batch, cfg.d_max, cfg.action_dim, generator=gen),
        "committed_mask": torch.arange(cfg.d_max)[None] < delay[:, None], "delay": delay,
        "chunk_future": torch.randn(batch, backend.chunk_size, cfg.action_dim, generator=gen),
        "chunk_pad": torch.zeros(batch, backend.chunk_size, dtype=torch.bool),
    }  # fmt: skip


def step_fn(adapter: FutureRTCAdapter, backend: Any, batch: dict[str, Any], policy: bool) -> Any:
    """One training step; returns ``(forward + loss, backward + Adam)`` callables."""
    weights = LossWeights(policy=10.0 if policy else 0.0)
    optimizer = torch.optim.Adam(adapter.parameters(), lr=1e-4)

    def forward() -> torch.Tensor:
        optimizer.zero_grad(set_to_none=True)
        out = adapter(
            batch["z_stale"], batch["z_init"], batch["s_stale"], batch["actions_committed"],
            batch["committed_mask"], batch["delay"],
        )  # fmt: skip
        generator = torch.Generator().manual_seed(0)
        return adapter_loss(adapter, out, batch, weights, backend, generator)["loss"]

    def backward(loss: torch.Tensor) -> None:
        loss.backward()
        optimizer.step()

    return forward, backward


def saved_bytes(forward: Callable[[], torch.Tensor], frozen: set[int]) -> tuple[Any, int]:
    """``(forward(), bytes autograd saved for backward)``: each storage once, no weights."""
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        if storage.data_ptr() not in frozen:
            seen[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = forward()
    return out, sum(seen.values())


def weight_ptrs(*modules: Any) -> set[int]:
    """Storage addresses of every parameter and buffer of ``modules``."""
    out = set()
    for m in modules:
        for t in [*m.parameters(), *m.buffers()]:
            out.add(t.untyped_storage().data_ptr())
    return out


def measure_step(
    backend: Any, adapter: FutureRTCAdapter, batch: dict, policy: bool, timed: int = 0
) -> dict:
    """Saved bytes and FLOPs of one step; with ``timed``, the median seconds of that many plain
    steps after a warm-up one (else the seconds of the counted step, for large shapes)."""
    from torch.utils.flop_counter import FlopCounterMode

    forward, backward = step_fn(adapter, backend, batch, policy)
    seconds = []
    for _ in range(timed + 1 if timed else 0):
        started = time.perf_counter()
        backward(forward())
        seconds.append(time.perf_counter() - started)
    counter = FlopCounterMode(display=False)
    started = time.perf_counter()
    with counter:
        loss, saved = saved_bytes(forward, weight_ptrs(adapter, backend.policy))
        backward(loss)
    counted = time.perf_counter() - started
    s = sorted(seconds[1:])[len(seconds[1:]) // 2] if timed else counted
    return {"s": s, "saved": saved, "flops": counter.get_total_flops()}


def tiny(name: str, folder: Path) -> dict[str, Any]:
    """Tiny checkpoint, batch 8: L_policy on over off (median of 5 plain steps each)."""
    backend = build(name, folder, None)
    adapter = make_adapter(backend, grid=4, dim=32, real=False)
    batch = make_batch(adapter, backend, TINY_BATCH, seed=0)
    runs = {p: measure_step(backend, adapter, batch, p, timed=5) for p in (False, True)}
    sec = {p: runs[p]["s"] for p in runs}
    saved = {p: runs[p]["saved"] for p in runs}
    return {
        "step_ms_off": 1000 * sec[False], "step_ms_on": 1000 * sec[True],
        "step_ratio": sec[True] / sec[False], "saved_mib_off": saved[False] / 2**20,
        "saved_mib_on": saved[True] / 2**20, "saved_ratio": saved[True] / saved[False],
    }  # fmt: skip


def step_params(backend: Any) -> int:
    """Parameters of the frozen policy that the step runs (LM + expert; no vision tower)."""
    return sum(
        p.numel()
        for n, p in backend.policy.named_parameters()
        if not any(part in n for part in ENCODER_PARTS)
    )


def real(name: str, root: Path) -> dict[str, Any]:
    """Real widths at depth 1 and 2, batch 1: per-layer figures, extrapolated."""
    spec, rows = REAL[name], {}
    for depth in (1, 2):
        backend = build(name, root / f"{name}_{depth}", depth)
        adapter = make_adapter(backend, spec["grid"], spec["dim"], real=True)
        batch = make_batch(adapter, backend, 1, seed=0)
        rows[depth] = {
            "on": measure_step(backend, adapter, batch, True),
            "off": measure_step(backend, adapter, batch, False),
            "params": step_params(backend),
            "adapter_params": sum(p.numel() for p in adapter.parameters()),
        }
        del backend, adapter
    return extrapolate(name, rows)


def extrapolate(name: str, rows: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """One layer = depth 2 - depth 1; memory and FLOPs at the real depth, batch 32.

    Per option: ``gib`` at batch 32, ``max_batch`` inside 24 GB (weights + Adam state of the
    adapter fixed, the rest per sample), ``tflops`` per batch-32 step. bf16 halves the fp32
    bytes measured; checkpointing keeps each layer's input ``[T, W]`` and one layer's saved
    tensors (recomputed in backward); the teacher prefix cache (its K, V per frame, read
    from disk) drops the teacher's forward, a third of the VLA's FLOPs (teacher forward,
    student forward, student backward for the inputs only: the weights are frozen).
    """
    spec, one, two = REAL[name], rows[1], rows[2]
    depth, b = spec["depth"], REAL_BATCH
    layer = {k: two["on"][k] - one["on"][k] for k in ("saved", "flops")}
    fixed = {k: one["on"][k] - layer[k] for k in ("saved", "flops")}
    adapter_saved, adapter_flops = one["off"]["saved"], one["off"]["flops"]
    tokens_prefix = 3 * spec["grid"] ** 2 + spec["prompt"]
    params = one["params"] + (depth - 1) * (two["params"] - one["params"])
    params += spec["vocab"] * spec["vlm"]  # the real text embedding
    adapter_state = 16 * one["adapter_params"]  # fp32 weights + grads + 2 Adam moments
    full = adapter_saved + fixed["saved"] + depth * layer["saved"]  # fp32, per sample
    layer_input = 2 * (tokens_prefix * spec["vlm"] + 50 * spec["expert"])  # bf16 [T, W]
    ckpt = (adapter_saved + fixed["saved"] + layer["saved"]) / 2 + depth * layer_input
    kv = depth * 2 * tokens_prefix * spec["kv"] * 2  # teacher prefix K, V per frame (bf16)
    flops = fixed["flops"] + depth * layer["flops"]  # per sample, adapter included
    vla_flops = flops - adapter_flops
    options = {  # name: (fixed bytes, bytes per sample, FLOPs per sample)
        "fp32": (4 * params + adapter_state, full, flops),
        "bf16": (2 * params + adapter_state, full / 2, flops),
        "bf16 + checkpointing": (2 * params + adapter_state, ckpt, flops + vla_flops / 3),
        "bf16 + checkpointing + teacher prefix cache": (
            2 * params + adapter_state, ckpt + kv, flops
        ),
    }  # fmt: skip
    table = {
        k: {"gib": round((f + b * p) / GIB, 1), "max_batch": int((GPU_GIB * GIB - f) // p),
            "tflops": round(b * fl / 1e12, 1)}
        for k, (f, p, fl) in options.items()
    }  # fmt: skip
    return {
        "step_s_cpu_depth1": one["on"]["s"], "step_s_cpu_depth2": two["on"]["s"],
        "step_s_cpu_depth1_off": one["off"]["s"],
        "layer_saved_mib_fp32": layer["saved"] / 2**20,
        "fixed_saved_mib_fp32": fixed["saved"] / 2**20,
        "adapter_saved_mib_fp32": adapter_saved / 2**20, "step_params_b": params / 1e9,
        "adapter_params_m": one["adapter_params"] / 1e6, "depth": depth, "batch": b,
        "step_tflops_batch32": b * flops / 1e12,
        "adapter_tflops_batch32": b * adapter_flops / 1e12,
        "teacher_kv_mib_per_frame": kv / 2**20, "options": table,
        "fits_24gb_at_32": [k for k, v in table.items() if v["max_batch"] >= b],
    }  # fmt: skip


def main() -> dict[str, Any]:
    """Run the benchmark, print a summary, return the figures."""
    torch.manual_seed(0)
    figures: dict[str, Any] = {"device": "cpu", "gpu": torch.cuda.is_available()}
    with tempfile.TemporaryDirectory(prefix="frtc-bench-cost-") as tmp:
        for name in ("smolvla", "pi05"):
            t = figures[f"tiny_{name}"] = tiny(name, Path(tmp) / f"tiny_{name}")
            print(
                f"tiny {name} (batch {TINY_BATCH}): step {t['step_ms_off']:.1f} ms -> "
                f"{t['step_ms_on']:.1f} ms with L_policy ({t['step_ratio']:.2f} x), saved "
                f"activations {t['saved_mib_off']:.2f} -> {t['saved_mib_on']:.2f} MiB "
                f"({t['saved_ratio']:.1f} x)"
            )
        if not is_quick():
            for name in ("smolvla", "pi05"):
                r = figures[f"real_{name}"] = real(name, Path(tmp))
                print(
                    f"real {name} widths, batch 1, fp32 on the cpu: step "
                    f"{r['step_s_cpu_depth1']:.1f} s at depth 1, "
                    f"{r['step_s_cpu_depth2']:.1f} s at depth 2 (L_policy off: "
                    f"{r['step_s_cpu_depth1_off']:.1f} s); one layer saves "
                    f"{r['layer_saved_mib_fp32']:.0f} MiB. At depth {r['depth']}, batch "
                    f"{r['batch']}: {r['step_params_b']:.2f} B frozen params in the step, "
                    f"{r['step_tflops_batch32']:.0f} TFLOP per step "
                    f"(the adapter alone: {r['adapter_tflops_batch32']:.1f})"
                )
                for option, row in r["options"].items():
                    print(
                        f"  {option:<44} {row['gib']:6.1f} GiB at batch {REAL_BATCH}, "
                        f"max batch {row['max_batch']:4d} in {GPU_GIB:.0f} GB, "
                        f"{row['tflops']:.0f} TFLOP/step"
                    )
    for key in list(figures):
        if isinstance(figures[key], dict):
            for sub, value in list(figures[key].items()):
                if not isinstance(value, dict | list):
                    figures[f"{key}.{sub}"] = value
    return figures


if __name__ == "__main__":
    main()

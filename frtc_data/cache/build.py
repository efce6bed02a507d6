"""``cache-latents`` as a library call: dataset + frozen encoder -> latent cache folder."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from frtc_data.cache import distributed
from frtc_data.cache.fingerprint import dataset_fingerprint
from frtc_data.cache.format import (
    LATENT_DTYPES,
    TASK_INDEX,
    CacheManifest,
    CameraSpec,
    EpisodeSpan,
    completed_episodes,
    read_manifest,
)
from frtc_data.cache.pipeline import (
    BackgroundWriter,
    BufferPool,
    FrameBatch,
    Prefetcher,
    core_budget,
    episode_batches,
)
from frtc_data.cache.source import DatasetSource, SourceEpisode, to_video_hint
from frtc_data.cache.stats import nonfinite
from frtc_data.cache.store import (
    FULL_ERRNOS,
    CacheStore,
    disk_full_error,
    drop_unreadable_markers,
    output_lock,
    prepare_output,
)
from frtc_data.encoders.base import FrozenEncoder, build_encoder
from frtc_data.errors import FrtcUserError

# testing aid: sleep this many seconds after each completed episode (to interrupt a real run)
SLOW_ENV = "FRTC_DEBUG_SLOW_EPISODE_S"
_FLOAT16_MAX = 65504.0


@dataclass
class CacheRequest:
    """Arguments of one ``cache-latents`` run."""

    dataset: Path  # LeRobot v3 dataset root
    encoder: str  # registry name
    output: Path  # cache folder
    checkpoint: Path | None = None  # encoder weights folder
    cameras: list[str] | None = None  # None: every RGB video camera
    batch_size: int = 64
    device: str = "auto"  # "auto" | "cpu" | "cuda" | "cuda:N"
    dtype: str = "float16"  # "float16" | "bfloat16"
    options: dict[str, Any] = field(default_factory=dict)  # encoder builder options
    state_key: str = "observation.state"
    action_key: str = "action"
    progress: bool = True  # show a progress bar (rank 0)
    encoder_threads: int | None = None  # torch threads of a CPU encoder; None: cores - 1


@dataclass
class CacheReport:
    """What a run did (this rank's share)."""

    output: Path
    episodes_total: int
    episodes_skipped: int  # complete before this run
    episodes_encoded: int
    frames_encoded: int  # camera frames (images) encoded by this rank
    seconds: float  # wall-clock time of the whole run
    encode_seconds: float  # wall-clock time of the decode + encode loop
    encode_cpu_seconds: float  # CPU time of this process (all threads) in that loop

    @property
    def frames_per_second(self) -> float:
        """Encoded camera frames per second of the decode + encode loop."""
        return self.frames_encoded / self.encode_seconds if self.encode_seconds > 0 else 0.0


def build_cache(request: CacheRequest) -> CacheReport:
    """Write (or finish) the cache of ``request``; safe to rerun after a kill."""
    if request.dtype not in LATENT_DTYPES:
        raise FrtcUserError(f"--dtype {request.dtype} is not one of {', '.join(LATENT_DTYPES)}")
    if request.batch_size < 1:
        raise FrtcUserError(f"--batch-size must be at least 1, got {request.batch_size}")
    if request.encoder_threads is not None and request.encoder_threads < 1:
        raise FrtcUserError(f"--encoder-threads must be at least 1, got {request.encoder_threads}")
    if request.state_key == request.action_key:
        raise FrtcUserError(
            f"--state-key and --action-key are both '{request.state_key}': name two different "
            "features (default observation.state and action)"
        )
    ranks = distributed.init_ranks()
    try:
        return _build(request, ranks)
    except BaseException as err:
        failure: BaseException = err
        if isinstance(err, OSError) and err.errno in FULL_ERRNOS:
            failure = disk_full_error(request.output, err)
        distributed.stop(ranks, failure)  # every rank ends with this rank's error
        if failure is not err:
            raise failure from err
        raise
    finally:
        distributed.shutdown(ranks)


def _build(request: CacheRequest, ranks: distributed.Ranks) -> CacheReport:
    started = time.perf_counter()
    source = DatasetSource(request.dataset)
    cameras = source.resolve_cameras(request.cameras)
    device = distributed.rank_device(request.device, ranks)
    encoder = build_encoder(request.encoder, request.checkpoint, **request.options).to(device)
    if not request.cameras and source.image_camera_keys:
        _check_image_cameras(source, encoder, cameras, ranks)
    cameras = _encoder_cameras_of(source, encoder, cameras, ranks, explicit=bool(request.cameras))
    source.check_video_spans(cameras)
    specs = [_probe(encoder, source, key, device, request.dtype) for key in cameras]
    manifest = _manifest(source, request, encoder, specs)
    _check_state_width(encoder, manifest.state_dim, request)
    root = Path(request.output)
    distributed.barrier(ranks)  # every rank is set up before rank 0 touches --output
    with output_lock(root, enabled=ranks.is_main):  # one run per folder; rank 0 holds it
        if ranks.is_main:  # creates the folder only once the columns are read and checked
            prepare_output(root, manifest, lambda: _columns(source, request))
            redo = drop_unreadable_markers(root)
            if redo:
                print(
                    f"note: encoding episode(s) {', '.join(map(str, redo))} again (their "
                    "completion markers were unreadable)",
                    file=sys.stderr,
                )
        distributed.barrier(ranks)
        if not ranks.is_main:
            prepare_output(root, manifest, lambda: {})  # validates; rank 0 created it
        done = completed_episodes(root)
        distributed.barrier(ranks)  # every rank has read the same markers before any writes
        pending = [e for e in source.episodes if e.index not in done]
        mine = distributed.shard(pending, ranks)
        frames, loop_started, loop_cpu = 0, time.perf_counter(), time.process_time()
        if mine:
            with core_budget(device, request.encoder_threads) as decode_threads:
                frames = _encode(
                    root, mine, cameras, source.fps, encoder, device, request, ranks, decode_threads
                )
        loop_seconds = time.perf_counter() - loop_started
        loop_cpu = time.process_time() - loop_cpu
        distributed.barrier(ranks)
        if ranks.is_main and not read_manifest(root).is_complete:
            CacheStore(root).finalize()  # also when a kill came after the last episode's marker
        distributed.barrier(ranks)
    return CacheReport(
        output=root,
        episodes_total=len(source.episodes),
        episodes_skipped=len(source.episodes) - len(pending),
        episodes_encoded=len(mine),
        frames_encoded=frames,
        seconds=time.perf_counter() - started,
        encode_seconds=loop_seconds,
        encode_cpu_seconds=loop_cpu,
    )


def encoder_cameras(encoder: FrozenEncoder) -> list[str] | None:
    """The cameras ``encoder`` has a net for (None: it encodes any camera).

    A LeRobot policy encoder lists them as ``cameras``, the demo encoder in its config.
    """
    cameras = getattr(encoder, "cameras", None)
    if cameras is None:
        cameras = encoder.identity().config.get("cameras")
    return None if cameras is None else [str(c) for c in cameras]


def _encoder_cameras_of(
    source: DatasetSource,
    encoder: FrozenEncoder,
    cameras: list[str],
    ranks: distributed.Ranks,
    *,
    explicit: bool,
) -> list[str]:
    """The cameras to cache: by default the dataset's video cameras the encoder reads.

    An encoder camera the dataset lacks is refused before anything is written (the frozen
    policy needs every one of them); a default camera the encoder has no net for is left out
    with a note.
    """
    needed = encoder_cameras(encoder)
    if needed is None:
        return cameras
    missing = [k for k in needed if k not in source.camera_keys]
    if missing:
        videos = ", ".join(source.camera_keys) or "none"
        raise FrtcUserError(
            f"the encoder reads camera(s) {', '.join(missing)}, which dataset {source.root} "
            f"does not have as video (its video cameras: {videos}): "
            "convert the recordings with those camera names (the mapping's feature keys), or "
            "use the checkpoint trained on this dataset's cameras"
        )
    if explicit:
        return cameras
    unused = [k for k in cameras if k not in needed]
    if unused and ranks.is_main:
        print(
            f"note: skipping {', '.join(unused)} (the encoder reads only {', '.join(needed)})",
            file=sys.stderr,
        )
    return [k for k in cameras if k in needed]


def _check_image_cameras(
    source: DatasetSource, encoder: FrozenEncoder, cameras: list[str], ranks: distributed.Ranks
) -> None:
    """Refuse an image-backed camera the encoder needs; announce the others the default skips."""
    needed = encoder_cameras(encoder) or []
    for key in source.image_camera_keys:
        if key in needed:
            raise FrtcUserError(
                f"camera {key} is stored as images in the dataset; the encoder needs it: only "
                "video cameras can be cached, so convert the dataset with that camera as video "
                f"({to_video_hint(source.root, source.meta.video_keys)}) or use a checkpoint "
                "built without it"
            )
    if ranks.is_main:
        print(
            f"note: skipping {', '.join(source.image_camera_keys)} (stored as images; only video "
            f"cameras are cached); caching {', '.join(cameras)} (choose video cameras explicitly "
            "with --cameras)",
            file=sys.stderr,
        )


def _check_state_width(encoder: FrozenEncoder, state_dim: int, request: CacheRequest) -> None:
    """Refuse a dataset whose state is not as wide as the VLA checkpoint reads (its adapter
    could never be trained with ``L_policy``, nor served), before anything is written."""
    wanted = getattr(encoder, "state_width", None)
    if wanted is None or wanted == state_dim:
        return
    raise FrtcUserError(
        f"--encoder {request.encoder}: the checkpoint {request.checkpoint} reads a state of "
        f"{wanted} values but the dataset's {request.state_key} has {state_dim}; cache a dataset "
        "of the robot the checkpoint was trained on (or pass --state-key for the feature it "
        "was trained on)"
    )


def _manifest(
    source: DatasetSource, request: CacheRequest, encoder: FrozenEncoder, specs: list[CameraSpec]
) -> CacheManifest:
    """The manifest this request produces (before any episode is complete)."""
    starts = np.cumsum([0] + [e.length for e in source.episodes])
    return CacheManifest(
        encoder=encoder.identity(),
        dataset_fingerprint=dataset_fingerprint(source.root),
        fps=source.fps,
        cameras=specs,
        episodes=[
            EpisodeSpan(e.index, int(s), e.length)
            for e, s in zip(source.episodes, starts, strict=False)
        ],
        state_dim=source.feature_dim(request.state_key, "--state-key"),
        action_dim=source.feature_dim(request.action_key, "--action-key"),
        tasks=source.tasks(),
        robot_type=str(source.meta.robot_type or ""),
        state_key=request.state_key,
        action_key=request.action_key,
    )


def _columns(source: DatasetSource, request: CacheRequest) -> dict[str, np.ndarray]:
    """The copied columns, by cache file name."""
    keys = [request.state_key, request.action_key, "episode_index", "frame_index"]
    has_tasks = "task_index" in source.features
    cols = source.read_columns([*keys, "task_index"] if has_tasks else keys)
    if source.unlisted_frames:
        print(
            f"note: leaving out the {source.unlisted_frames} frames of episode(s) "
            f"{', '.join(map(str, source.unlisted_episodes[:8]))} in the data files: "
            "meta/episodes does not list them",
            file=sys.stderr,
        )
    frame_index = np.concatenate([np.arange(e.length) for e in source.episodes])
    episode_index = np.concatenate([np.full(e.length, e.index) for e in source.episodes])
    if not (
        np.array_equal(cols["frame_index"], frame_index)
        and np.array_equal(cols["episode_index"], episode_index)
    ):
        raise FrtcUserError(
            f"dataset {source.root}: the episode_index/frame_index columns disagree with the "
            "episodes metadata; the dataset is corrupt (re-convert it)"
        )
    # [N, dim]: LeRobot stores a feature of shape (1,) as a plain column, read as [N]
    where = (episode_index, frame_index)
    state = _float32_column(source.root, "state", request.state_key, cols, where)
    action = _float32_column(source.root, "action", request.action_key, cols, where)
    return {
        "state.npy": state,
        "action.npy": action,
        "episode_index.npy": cols["episode_index"].astype(np.int64),
        "frame_index.npy": frame_index.astype(np.int64),
        TASK_INDEX: (
            cols["task_index"].astype(np.int64)
            if has_tasks
            else np.zeros(len(frame_index), np.int64)
        ),
    }


def _float32_column(
    root: Path,
    column: str,
    key: str,
    cols: dict[str, np.ndarray],
    where: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """Feature ``key`` of ``cols`` as the cache's float32 ``[N, dim]``; NaN or inf, or a
    float64 value beyond float32's range (it would be stored as inf), is refused."""
    values = cols[key].reshape(len(where[0]), -1)
    _check_finite(root, column, key, values, where)
    with np.errstate(over="ignore"):
        narrow = values.astype(np.float32)
    _check_finite(root, column, key, narrow, where, values)
    return narrow


def _check_finite(
    root: Path,
    column: str,
    key: str,
    values: np.ndarray,
    where: tuple[np.ndarray, np.ndarray],
    source: np.ndarray | None = None,
) -> None:
    """Refuse NaN or inf in a copied column ``[N, dim]``; ``where``: (episode, frame) ``[N]``.
    ``source``: the finite float64 values ``values`` were narrowed from (then the bad ones are
    out of float32's range)."""
    bad = nonfinite(values)
    if bad is None:
        return
    row, dim = bad.row, bad.dim
    episode_index, frame_index = where
    episodes = len(np.unique(episode_index[bad.rows]))
    value, what = values[row, dim], "non-finite"
    if source is not None:
        value, what = f"{source[row, dim]:g}", "beyond float32's range, which the cache stores"
    raise FrtcUserError(
        f"dataset {root}: {column} ('{key}') is {value} at "
        f"episode {episode_index[row]}, frame {frame_index[row]}, dimension {dim} ({what}: "
        f"{_count(bad.count, 'value')} in {_count(episodes, 'episode')}): fix or drop those "
        "episodes (e.g. with LeRobot's delete_episodes) and run cache-latents again"
    )


def _count(n: int, noun: str) -> str:
    """``1 value``, ``3 values``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _probe(
    encoder: FrozenEncoder, source: DatasetSource, key: str, device: torch.device, dtype: str
) -> CameraSpec:
    """Run the encoder once on a blank frame of ``key`` to learn (and check) its output."""
    height, width = (int(v) for v in source.features[key]["shape"][:2])
    blank = torch.zeros((1, height, width, 3), dtype=torch.uint8, device=device)
    with torch.inference_mode():
        out = encoder.encode(blank, key)
    gh, gw = encoder.grid
    if tuple(out.shape) != (1, gh * gw, encoder.dim):
        raise FrtcUserError(
            f"encoder '{encoder.name}' returned {list(out.shape)} for camera {key}, expected "
            f"[1, {gh * gw}, {encoder.dim}] (grid {gh}x{gw})"
        )
    return CameraSpec(key=key, grid=[gh, gw], dim=encoder.dim, dtype=dtype)


def to_storage(latents: torch.Tensor, dtype: str) -> np.ndarray:
    """float32 ``[B, T, D]`` (any device) -> storage array (float16, or bfloat16 bits as uint16)."""
    peak = float(latents.abs().amax())  # NaN stays NaN and fails both checks
    if dtype == "float16":
        if not peak <= _FLOAT16_MAX:
            raise FrtcUserError(
                f"latents reach {peak:g}, beyond float16 (max {_FLOAT16_MAX:g}) or NaN: "
                "use --dtype bfloat16"
            )
        return latents.to(torch.float16).cpu().numpy()
    if not peak < float("inf"):
        raise FrtcUserError("the encoder produced non-finite latents (NaN or inf)")
    return latents.to(torch.bfloat16).view(torch.int16).cpu().numpy().view(np.uint16)


def _encode(
    root: Path,
    episodes: list[SourceEpisode],
    cameras: list[str],
    fps: float,
    encoder: FrozenEncoder,
    device: torch.device,
    request: CacheRequest,
    ranks: distributed.Ranks,
    decode_threads: int,
) -> int:
    """Encode this rank's episodes into the cache; returns the camera frames encoded."""
    store = CacheStore(root)
    rows = {e.index: e.start for e in store.manifest.episodes}
    spans = {e.index: e for e in store.manifest.episodes}
    pool = BufferPool(pin=device.type == "cuda")
    batches = episode_batches(
        episodes, cameras, rows, fps, request.batch_size, pool, decode_threads
    )
    prefetch = Prefetcher(batches)
    total = sum(e.length for e in episodes) * len(cameras)
    bar = tqdm(
        total=total,
        unit="frame",
        unit_scale=True,
        desc=f"encoding {len(episodes)} episodes x {len(cameras)} cameras",
        disable=not (request.progress and ranks.is_main),
        mininterval=0.5,
    )
    slow = float(os.environ.get(SLOW_ENV, "0") or 0)
    frames = 0
    writer = BackgroundWriter(store)
    try:
        for batch in prefetch:
            distributed.check(ranks)  # another rank failed: stop with its error
            values = _encode_one(encoder, batch, device, request.dtype, pool)
            writer.write(batch.episode.index, batch.camera, batch.row, values)
            frames += batch.count
            bar.update(batch.count)
            if batch.episode_done:
                writer.mark_complete(spans[batch.episode.index])
                if slow:
                    writer.flush()  # the marker is on disk while this run sleeps
                    time.sleep(slow)
        writer.flush()
    finally:
        writer.close()
        prefetch.close()
        bar.close()
        store.close()
    return frames


def _encode_one(
    encoder: FrozenEncoder,
    batch: FrameBatch,
    device: torch.device,
    dtype: str,
    pool: BufferPool,
) -> np.ndarray:
    """Encode one batch (one transfer to ``device``); its rows in the storage dtype."""
    frames = batch.frames.to(device, non_blocking=True)
    with torch.inference_mode():
        values = to_storage(encoder.encode(frames, batch.camera), dtype)  # synchronises
    pool.give(batch.buffer)
    return values

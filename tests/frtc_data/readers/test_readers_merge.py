"""The block merge on hand-made blocks: exact order, lazy loading, key filtering."""

from __future__ import annotations

from frtc_data.readers.merge import Block, Entry, merge_blocks


def _block(order: int, times: list[int], key: int, loads: list[int]) -> Block:
    def load(keys: frozenset[int]) -> list[Entry]:
        loads.append(order)
        if key not in keys:
            return []
        return sorted((t, order, pos, key, b"") for pos, t in enumerate(times))

    return Block(start_ns=min(times), order=order, keys=frozenset({key}), load=load)


def test_overlapping_blocks_merge_by_time_then_file_order() -> None:
    loads: list[int] = []
    blocks = [
        _block(200, [5, 6, 9], key=1, loads=loads),  # later in the file, overlaps the first
        _block(100, [1, 5, 7], key=1, loads=loads),
        _block(300, [20, 21], key=1, loads=loads),
    ]
    got = [(t, order, pos) for t, order, pos, _, _ in merge_blocks(blocks, frozenset({1}))]
    assert got == [
        (1, 100, 0),
        (5, 100, 1),  # tie at 5: the block earlier in the file first
        (5, 200, 0),
        (6, 200, 1),
        (7, 100, 2),
        (9, 200, 2),
        (20, 300, 0),
        (21, 300, 1),
    ]
    assert loads == [100, 200, 300]


def test_blocks_load_only_when_the_merge_reaches_them() -> None:
    loads: list[int] = []
    blocks = [_block(i, [10 * i, 10 * i + 5], key=1, loads=loads) for i in range(1, 5)]
    stream = merge_blocks(blocks, frozenset({1}))
    assert next(stream)[0] == 10
    assert loads == [1]  # the block starting at 20 is not read yet
    assert [e[0] for e in stream] == [15, 20, 25, 30, 35, 40, 45]


def test_blocks_without_wanted_keys_are_never_loaded() -> None:
    loads: list[int] = []
    blocks = [_block(1, [1, 2], key=1, loads=loads), _block(2, [3], key=2, loads=loads)]
    assert [e[0] for e in merge_blocks(blocks, frozenset({2}))] == [3]
    assert loads == [2]

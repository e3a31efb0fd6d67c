"""Torch thread count for small-batch inference.

A single observation or a pair of clouds is too little work to split across threads: measured on the
2-core development machine (2026-12-15, under load), ``predict`` ran 542-729 calls/s on one torch thread
against 79-129 on two, and a pose-estimator pair 0.8-2.3 ms against 6-24 ms.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def torch_threads(num_threads: int | None) -> Iterator[None]:
    """Run the block with ``num_threads`` torch CPU threads (``None``: unchanged), then restore them."""
    if num_threads is None:
        yield
        return
    import torch  # only when asked: callers without a thread setting need not import torch here

    previous = torch.get_num_threads()
    if previous == num_threads:
        yield
        return
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)

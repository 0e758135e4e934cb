"""Data-parallel training across processes: ``learn()`` under ``torchrun``.

    torchrun --nproc_per_node=2 train.py          # or: imle train --nproc 2 ...
    torchrun --nnodes=2 --node_rank=R --rdzv_endpoint=HOST:29500 --nproc_per_node=8 train.py

When the process was started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment),
``learn()`` joins the process group (gloo on CPU, NCCL on CUDA, each rank on GPU
``LOCAL_RANK``), copies rank 0's weights and normalisers to every rank, and then each
rank draws its own windows (``batch_size`` per rank, its own seed) while the gradients
are summed across ranks after every backward pass, so that every rank takes the same
optimiser step and the EMA, which every rank updates, stays identical.

Why a gradient all-reduce rather than the ``DistributedDataParallel`` wrapper: DDP's
reducer hooks fire for a backward that follows the wrapped module's ``forward``, but the
losses here call the policy's parts (encoder, generator) several times per step, some
without gradient (RS-IMLE's candidates), and a rank whose batch RS-IMLE rejects whole has
no backward at all. One flat all-reduce of the gradients per step (the operation DDP's
buckets perform) keeps every rank in step in all of these cases.

Losses are normalised over the global batch: each rank back-propagates the sum of its
per-datapoint losses divided by the number of datapoints kept on all ranks (RS-IMLE
keeps only datapoints with a candidate beyond epsilon), so N processes compute the
gradient of one process with the N batches together.

Rank 0 alone shows progress, logs, computes validation losses, runs callbacks (their
decision to stop is sent to every rank, as is the time budget's step count), and
writes checkpoints (``save`` on another rank writes nothing).
"""

from __future__ import annotations

import atexit
import contextlib
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class Group:
    """This process's place in the training processes (``world == 1``: alone)."""

    rank: int = 0
    world: int = 1
    rows_of_one_batch: bool = False  # ranks split one global batch by rows (tests)

    @property
    def active(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


_ROWS_OF_ONE_BATCH = False
_GROUP = Group()


def current() -> Group:
    """The group ``learn()`` runs in (world 1 until :func:`join` has run)."""
    return _GROUP


def is_main_process() -> bool:
    return _GROUP.rank == 0


def launched_by_torchrun() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def join(device: torch.device) -> Group:
    """Join torchrun's process group if this process is one of several; returns it."""
    global _GROUP
    if not launched_by_torchrun():
        _GROUP = Group()
        return _GROUP
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend)
        atexit.register(_leave)
    _GROUP = Group(dist.get_rank(), dist.get_world_size(), _ROWS_OF_ONE_BATCH)
    return _GROUP


def _leave() -> None:
    """At exit: wait for every rank (rank 0 may still be writing its checkpoint), then
    tear the process group down. A rank that exits with the group alive can abort in
    its communication threads' destructors ("terminate called without an active
    exception"), and torchrun then reports the whole run failed."""
    if dist.is_initialized():
        try:
            dist.barrier()
        finally:
            dist.destroy_process_group()


def device_for_rank(device: torch.device) -> torch.device:
    """Under torchrun each rank takes GPU ``LOCAL_RANK`` when ``device`` is CUDA."""
    if device.type == "cuda" and launched_by_torchrun() and device.index is None:
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return device


@contextlib.contextmanager
def rows_of_one_batch():
    """Make sharding deterministic (for tests): every rank draws the batch one process
    would draw and keeps rows ``rank::world``, with the random draws of the losses made
    for the whole batch and split the same way (:func:`randn`). Without latent reuse, and
    with vector observations (image crops draw per image), N processes then take the
    steps of one process to float rounding."""
    global _ROWS_OF_ONE_BATCH
    _ROWS_OF_ONE_BATCH = True
    try:
        yield
    finally:
        _ROWS_OF_ONE_BATCH = False


def _rows(draw, shape, device):
    g = _GROUP
    if not (g.active and g.rows_of_one_batch):
        return draw((shape[0], *shape[1:]), device)
    return draw((shape[0] * g.world, *shape[1:]), device)[g.rank::g.world]


def randn(shape, device) -> torch.Tensor:
    """``torch.randn(shape)`` for a batch, the first axis being its datapoints."""
    return _rows(lambda s, d: torch.randn(s, device=d), tuple(shape), device)


def rand(shape, device) -> torch.Tensor:
    """``torch.rand(shape)`` for a batch (see :func:`randn`)."""
    return _rows(lambda s, d: torch.rand(s, device=d), tuple(shape), device)


def randint(high: int, shape, device) -> torch.Tensor:
    """``torch.randint(high, shape)`` for a batch (see :func:`randn`)."""
    return _rows(lambda s, d: torch.randint(0, high, s, device=d), tuple(shape), device)


def broadcast_module(module: nn.Module) -> None:
    """Rank 0's parameters and buffers to every rank."""
    for tensor in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(tensor.data, src=0)


def global_count_and_sum(count: int, total: float, device) -> tuple[float, float]:
    """Datapoints kept and their summed loss over all ranks."""
    t = torch.tensor([float(count), float(total)], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return float(t[0]), float(t[1])


def all_reduce_gradients(params: list[nn.Parameter]) -> None:
    """Sum the gradients of every rank in one flat buffer (missing gradients count 0)."""
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    offset = 0
    for p in params:
        summed = flat[offset:offset + p.numel()].view_as(p)
        if p.grad is None:
            p.grad = summed.clone()
        else:
            p.grad.copy_(summed)
        offset += p.numel()


def agree(stop: bool, planned: int, device) -> tuple[bool, int]:
    """Rank 0's decision to stop, and its planned step count, on every rank."""
    t = torch.tensor([int(stop), planned], dtype=torch.int64, device=device)
    dist.broadcast(t, src=0)
    return bool(t[0]), int(t[1])

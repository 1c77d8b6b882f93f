"""Batched tensor functions replayed as TorchScript traces: the same operations without Python's per-call cost.

The planner's rounds evaluate a few hundred small states at a time, so their time is that of
dispatching a few thousand small torch operations from Python, not of arithmetic. A trace
(:func:`torch.jit.trace`) records the aten operations one call makes and replays them from
TorchScript's C++ interpreter: the same kernels on the same data in the same order, so the same
results bit for bit, with less overhead per operation.

A trace is exact only for inputs that take the same Python-level branches as the input it was
recorded on. :class:`TracedBatch` therefore records one trace per *shape class* of its input, a
key the caller computes from the input's shape for every branch its function takes on a shape
(batch sizes are recorded symbolically, so one trace serves every size of a class). Branches on
tensor values have no place in a traced function: :func:`trace` raises when the function converts
a tensor to a Python value (TorchScript's ``TracerWarning``) instead of returning a trace that
would be wrong for other inputs.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

import torch

Out = TypeVar("Out")


class TracedBatch(Generic[Out]):
    """``fn(x)`` for batches ``x`` (M, D), replayed from one trace per shape class of ``x``.

    Attributes:
        traces: the recorded traces by shape class (filled on first use of each class).
    """

    def __init__(self, fn: Callable[[torch.Tensor], Out], shape_class: Callable[[torch.Tensor], Hashable]) -> None:
        """``fn`` of one tensor, returning a tensor or a tuple of tensors; ``shape_class(x)`` keys its traces.

        ``fn`` may read only constants besides ``x`` (what it reads is frozen into the trace).
        """
        self.fn = fn
        self.shape_class = shape_class
        self.traces: dict[Hashable, Callable[[torch.Tensor], Out]] = {}

    def __call__(self, x: torch.Tensor) -> Out:
        key = self.shape_class(x)
        traced = self.traces.get(key)
        if traced is None:
            traced = self.traces[key] = trace(self.fn, x)
        return traced(x)


def trace(fn: Callable[[torch.Tensor], Out], x: torch.Tensor) -> Callable[[torch.Tensor], Out]:
    """A TorchScript trace of ``fn`` recorded on ``x``.

    Raises:
        RuntimeError: ``fn`` converts a tensor to a Python value (a branch or a count that the trace
            would freeze at this input's value); the message names the line.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", torch.jit.TracerWarning)
        # torch.jit.trace is deprecated in favour of torch.compile and torch.export, but neither replays the
        # same kernels from C++ (compile generates fused kernels of its own, whose rounding may differ;
        # export's modules call their operations from Python), and the project pins its torch release.
        warnings.filterwarnings("ignore", message=r".*torch\.jit\.trace.* is deprecated", category=DeprecationWarning)
        traced = torch.jit.trace(fn, (x,), check_trace=False)
    for w in caught:
        # Tensors made from Python constants (index lists) are rightly constants of the trace; a tensor made
        # from data passes through a conversion to Python first, which is reported on its own.
        if not issubclass(w.category, torch.jit.TracerWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        elif "registered as constants" not in str(w.message):
            name = getattr(fn, "__qualname__", repr(fn))
            raise RuntimeError(f"cannot trace {name}: {w.filename}:{w.lineno}: {w.message}")
    return traced  # type: ignore[return-value]

"""FLOP counting split into forward and backward, on torch's ``torch.utils.flop_counter``.

Counts matmul-class ops only (element-wise ops and the optimiser step count zero). An op counts as
backward when the autograd engine is executing a graph node while it runs, or when the caller says so
(a network's hand-written ``backprop``, which runs without autograd). :class:`SplitFlopCounter` is the
counter :class:`~bench.measure.compute.ComputeInstrument` runs its sampled calls under;
:func:`count_flops` counts one callable.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.utils import flop_counter as _flop_counter
from torch.utils.flop_counter import FlopCounterMode

_TORCH_MODE = getattr(_flop_counter, "_FlopCounterMode", None)  # torch >= 2.4 (pyproject's floor)
_RAW_DISPATCH = getattr(vars(_TORCH_MODE).get("__torch_dispatch__"), "__wrapped__", None) if _TORCH_MODE else None

if _RAW_DISPATCH is not None:
    class _CountingMode(_TORCH_MODE):
        """torch's counting dispatch mode (the same ``__torch_dispatch__``: decomposition, skipped ops, counting)
        minus the lazy ``torch._dynamo.disable`` torch wraps it in so that ``torch.compile`` skips the mode's
        frames: that wrapper imports ``torch._dynamo`` on the first op dispatched to the mode, 1.5–2.4 s per
        process on this VM (the campaign's runs, all made before, spent 3.2–4.6 s each on sampling FLOPs, on
        average per algorithm). Nothing here runs under ``torch.compile``."""

        @classmethod
        def _should_skip_dynamo(cls) -> bool:
            return False

        __torch_dispatch__ = _RAW_DISPATCH


class SplitFlopCounter(FlopCounterMode):
    """``FlopCounterMode`` that keeps forward and backward FLOPs apart (``.forward``, ``.backward``).

    An op counts as backward when the autograd engine is executing a graph node while it runs, or when
    ``in_backward()`` says so (the instrument: inside a network's hand-written ``backprop``).
    """

    def __init__(self, in_backward: Callable[[], bool] = lambda: False):
        super().__init__(display=False)
        self.forward = 0
        self.backward = 0
        self.in_backward = in_backward

    def __enter__(self):
        self.forward = self.backward = 0
        if _RAW_DISPATCH is None:  # another torch: its own mode, as is
            return super().__enter__()
        # no module tracker either (it hooks every module call; the counts here are not per module)
        self.mode = _CountingMode(self)
        self.mode.__enter__()
        return self

    def __exit__(self, *args):
        if _RAW_DISPATCH is None:
            return super().__exit__(*args)
        mode, self.mode = self.mode, None
        return mode.__exit__(*args)

    def _count_flops(self, func_packet, out, args, kwargs):
        formula = self.flop_registry.get(func_packet)
        if formula is not None:
            flops = formula(*args, **kwargs, out_val=out)
            if self.in_backward() or torch._C._current_autograd_node() is not None:
                self.backward += flops
            else:
                self.forward += flops
        return out


def count_flops(fn: Callable[[], Any]) -> tuple[int, int]:
    """(forward FLOPs, backward FLOPs) of ``fn()`` (e.g. a Linear on [B, in]: 2·B·in·out forward)."""
    with SplitFlopCounter() as counter:
        fn()
    return counter.forward, counter.backward

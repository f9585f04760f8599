"""The paper's Table II: its analytic forward (FP) and backward (BP) propagations per critic update,
the values ``bench profile`` and the report set the measured counts against."""

from __future__ import annotations


def analytic_table2(algo_id: str) -> tuple[int, int] | None:
    """The paper's Table II (FP, BP) per critic update for a registry id, or None if it has no entry.

    DDPG 1/1, TD3 2/2, MDDPG(n) 1/1, MMDDPG(n) n/1 (the paper states it for the mixture over k = 1..n,
    i.e. ``avg`` and ``min``; ``avg1``, SAC and remedies on TD3/SAC are not in the table).
    """
    from algorithms.registry import parse

    spec = parse(algo_id)
    if spec.extra:  # a preset with a changed remedy axis (``td3+policy_delay=1``) is not in the paper's table
        return None
    if spec.base == "td3" and spec.n == 1 and spec.mixture == "fixed":
        return 2, 2
    if spec.base != "ddpg":
        return None
    if spec.mixture == "fixed":
        return 1, 1
    if spec.mixture in ("avg", "min"):
        return spec.n, 1
    return None

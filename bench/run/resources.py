"""What a grid needs before it starts: memory per run and disk for its checkpoints and database rows
(:func:`check_resources`), so a grid that cannot fit is refused in one line instead of dying mid-way (or taking
the machine down with it).

Sizes are float32 counts × 4 bytes, from the config's own sizes (DESIGN §2: the networks of
:mod:`algorithms.networks`, :mod:`algorithms.model`; the buffer of :mod:`algorithms.buffer`). An MLP with layer
widths ``[d_0, …, d_L]`` has ``Σ_l (d_l + 1) · d_{l+1}`` parameters. Shapes: O = obs_dim, A = act_dim,
B = batch_size, k = max(n, diag_n) (the windows of paper Eq. n-step target, and the diagnostic ones), C =
critics, q = max(quantiles, 1), M = model_members, H = horizon; Σh = the sum of a network's hidden widths.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from algorithms.config import Config

FLOAT = 4
GIB = 2**30
PROCESS_BYTES = int(0.5 * GIB)
"""What one worker process needs besides what is counted here (torch, the simulator): a rough floor."""
CHECKPOINT_EXTRA = 256 * 2**10
"""A checkpoint's share that no size of the config gives (RNG states, counters, the instruments' reservoir)."""
PICKLED = 1.5
"""Checkpoint file bytes per payload byte: the payload is pickled inside its checksummed wrapper by
``torch.save``'s protocol 2, which writes ``bytes`` as latin-1 text (a byte ≥ 0x80 takes two; measured 1.35 on a
1,000-step Pendulum run)."""
ROW_BYTES = 200
"""Bytes one metric row takes in the database (SQLite, with its index; the campaign's: ≈ 175)."""
METRICS_PER_EVAL = 100
"""Metric rows one evaluation writes, at most (≈ 80 with every instrument on)."""
WAL_BYTES = 4 * 2**20
"""The SQLite write-ahead log beside a database that is being written (reset at 1,000 pages: ≈ 4 MB)."""
MAX_GRID_RUNS = 100_000
"""Runs one command may hold (algorithms × tasks × seeds): more cannot be registered, let alone run."""


def mlp_params(sizes: list[int]) -> int:
    """Parameters of an MLP with layer widths ``sizes`` (weights and biases)."""
    return sum((a + 1) * b for a, b in itertools.pairwise(sizes))


@dataclass(frozen=True)
class RunNeeds:
    """One run's sizes in bytes (``parameters``: a count)."""

    parameters: int
    """Learned parameters: actor, critics (and the model ensemble)."""
    networks: int
    """Weights, gradients and Adam's two moments of every learned parameter, plus the target copies."""
    replay: int
    batch: int
    """One update's tensors: the sampled windows and every network's activations and their gradients."""
    checkpoint: int
    """One checkpoint file: weights, Adam's moments, target copies and the replay buffer."""
    database: int
    """The run's metric rows."""

    @property
    def memory(self) -> int:
        """Resident at the peak: the process, networks, buffer, one update's tensors, and at a checkpoint a copy
        of the buffer (``state_dict``), its serialised payload and the pickled wrapper (≤ 2 checkpoints)."""
        return PROCESS_BYTES + self.networks + self.replay + self.batch + self.replay + 2 * self.checkpoint


def _critic_hidden(c: Config) -> tuple[int, ...]:
    return getattr(c, "critic_hidden", ()) or c.hidden  # () = the actor's (a field newer configs have)


def run_needs(config: dict, obs_dim: int, act_dim: int) -> RunNeeds:
    """:class:`RunNeeds` of a run of ``config`` on a task with ``obs_dim`` × ``act_dim`` (exact integers: a size
    absurd enough to overflow anything shows as a huge number, not an error)."""
    c = Config.from_dict(config)
    O, A = int(obs_dim), int(act_dim)
    hidden, critic_hidden = list(c.hidden), list(_critic_hidden(c))
    q = max(c.quantiles, 1)
    actor = mlp_params([O, *hidden, (2 if c.policy == "gaussian" else 1) * A]) + (c.policy == "gaussian")  # log α
    critics = c.critics * mlp_params([O + A, *critic_hidden, q])
    model = c.model_members * mlp_params([O + A, *c.model_hidden, O + 2]) if c.expansion != "none" else 0
    learned = actor + critics + model
    targets = critics + (actor if c.policy == "deterministic" else 0)
    # weights + gradients + Adam's m and v, and the target copies
    networks = FLOAT * (4 * learned + targets)

    capacity = min(c.buffer_size, c.total_steps)
    replay = capacity * (FLOAT * (O + A + 1) + 2 + 8) * 105 // 100  # obs, action, reward, 2 flags, final-obs ref

    B, k, C = c.batch_size, max(c.n, c.diag_n), c.critics
    ha, hc, hm = sum(hidden), sum(critic_hidden), sum(c.model_hidden)
    floats = B * k * (O + A + 2)  # the windows: next_obs [B, k, O], returns and discounts [B, k]
    floats += B * k * (ha + A + C * (hc + q))  # the target actor and critics at every bootstrap state
    floats += 3 * B * C * (O + A + hc + q)  # the critic step: its inputs, activations and their gradients
    floats += 3 * B * (ha + A + C * (hc + q))  # the actor step, through the critics
    if c.expansion != "none":
        M, H = c.model_members, c.horizon + 1
        floats += B * H * M * (O + A + hm + O + 2 + ha + C * (hc + q))  # imagined rollouts and their targets
        floats += 3 * c.model_batch_size * M * (O + A + hm + O + 2)  # one model step
    batch = FLOAT * floats

    checkpoint = int(PICKLED * (FLOAT * (3 * learned + targets) + replay + CHECKPOINT_EXTRA))
    evaluations = c.total_steps // c.eval_every + 1
    database = evaluations * METRICS_PER_EVAL * ROW_BYTES
    return RunNeeds(learned, networks, replay, batch, checkpoint, database)


def size_text(n: float) -> str:
    """``1536`` → ``'1.5 KiB'``; binary units up to EiB, then powers of ten of EiB."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"


def _largest_part(needs: RunNeeds, c: Config, env: str) -> tuple[str, str]:
    """(what most of a run's memory is, the fields that lower it)."""
    k, hc = max(c.n, c.diag_n), sum(_critic_hidden(c))
    networks = (f"its networks ({needs.parameters:.3g} parameters, with gradients, Adam's two moments and target "
                "copies)")
    replay = (f"its replay buffer ({min(c.buffer_size, c.total_steps):.3g} transitions of {env}, copied once more "
              "to write each checkpoint)")
    batch = (f"one update's tensors (batch_size {c.batch_size:.3g} × {k:.3g} windows through {c.critics:.3g} "
             f"critic(s) of {hc:.3g} hidden units)")
    parts = {
        "networks": (needs.networks, networks, "hidden, critics, quantiles or model_hidden"),
        "replay": (needs.replay * (2 + 2 * PICKLED), replay, "buffer_size"),
        "batch": (needs.batch, batch, "batch_size, n, diag_n, hidden or critics"),
    }
    _, text, fields = max(parts.values(), key=lambda p: p[0])
    return text, fields


def _mem_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _existing(path: str | Path) -> Path:
    p = Path(path).absolute()
    return next(q for q in (p, *p.parents) if q.exists())


def check_resources(specs: list, workers: int, disk_root: str | Path, db_file: str | None = None,
                    copies: int = 1) -> None:
    """Raise ``MemoryError``/``OSError`` with a one-line message when the grid cannot fit (before any run starts).

    Memory: the ``workers`` runs that need most, at once (:attr:`RunNeeds.memory` each), against
    ``MemAvailable``. Disk, where checkpoints go: one checkpoint per run (a finished run keeps one), and for the
    runs in flight two more (the previous generation is kept while the next one is written); where the SQLite
    file ``db_file`` is, every run's metric rows and the write-ahead log (on one file system: added up).
    ``copies``: the grid runs this many times over, with other configs of the same sizes (a study's trials).
    """
    import suites

    if not specs:
        return
    cache: dict[str, RunNeeds] = {}
    rows = []
    for s in specs:
        key = json.dumps([s.env, {k: v for k, v in s.config.items() if k != "seed"}], sort_keys=True, default=str)
        if key not in cache:
            info = suites.env_info(s.env)
            cache[key] = run_needs(s.config, info["obs_dim"], info["act_dim"])
        rows.append((cache[key], s))
    by_memory = sorted(rows, key=lambda r: -r[0].memory)
    at_once = by_memory[:max(1, workers)]
    memory = sum(n.memory for n, _ in at_once)
    available = _mem_available()
    if available is not None and memory > available:
        needs, spec = by_memory[0]
        what, fields = _largest_part(needs, Config.from_dict(spec.config), spec.env)
        raise MemoryError(f"memory: {spec.algo} on {spec.env} needs {size_text(needs.memory)} per run, most of it "
                          f"{what}; {len(at_once)} run(s) at once need {size_text(memory)}, {size_text(available)} "
                          f"free (lower {fields}, or --workers)")

    root = _existing(disk_root)
    needs, spec = max(rows, key=lambda r: r[0].checkpoint)
    flying = sorted((n.checkpoint for n, _ in rows), reverse=True)[:max(1, workers)]
    ckpt = copies * sum(n.checkpoint for n, _ in rows) + 2 * sum(flying)
    ckpt_text = (f"checkpoints of {copies * len(rows):,} run(s) (one each, 3 while a run trains: the previous generation is "
                 f"kept while the next one is written; {spec.algo} on {spec.env}: {size_text(needs.checkpoint)})")
    places = {root: [ckpt, ckpt_text]}
    if db_file:
        place = _existing(Path(db_file).parent)
        place = root if place == root or _device(place) == _device(root) else place
        db = copies * sum(n.database for n, _ in rows) + WAL_BYTES
        db_text = f"the database rows of {copies * len(rows):,} run(s) ({size_text(db)})"
        if place in places:
            places[place][0] += db
            places[place][1] += f" and {db_text}"
        else:
            places[place] = [db, db_text]
    for place, (need, text) in places.items():
        free = shutil.disk_usage(place).free
        if need > free:
            raise OSError(f"disk: {text} need {size_text(need)} on {place}, {size_text(free)} free (lower "
                          "buffer_size or the grid, or give --checkpoint-dir / --db more space)")


def _device(path: Path) -> int | None:
    try:
        return os.stat(path).st_dev
    except OSError:
        return None


def check_grid_size(algos: int, envs: int, seeds: int) -> None:
    """``ValueError`` (one line) when algorithms × tasks × seeds exceeds :data:`MAX_GRID_RUNS`."""
    runs = algos * envs * seeds
    if runs > MAX_GRID_RUNS:
        raise ValueError(f"the grid would hold {runs:.3g} runs ({algos} algorithm(s) × {envs} task(s) × {seeds:,} "
                         f"seed(s)); at most {MAX_GRID_RUNS:,} per command")

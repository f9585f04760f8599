"""Executing one run inside a worker process: checkpoints, resume, failure isolation.

:func:`execute` trains one :class:`~bench.run.grid.RunSpec` to completion (or resumes it from its
checkpoint) with the measuring instruments attached, and writes its metrics rows, run stats and final
status to the database. It first *claims* the run (:mod:`bench.run.leases`), so two processes never
train one run at once, and every write of the run's data is fenced by that claim
(:func:`~bench.run.leases.owner_fence`: checked in the write's own transaction; a worker taken over writes nothing more).

Checkpoints live beside the database (:func:`checkpoint_root`: ``<db folder>/runs/<run-id>/``), whatever
``--out`` is, and the runs row records the path; a resume uses that stored path where a checkpoint exists
there, else the checkpoint root of this call (:func:`choose_checkpoint`). Each is written atomically (temp file, fsync, rename;
the previous one is kept as ``checkpoint.prev.pt``) and carries a SHA-256 of its payload and the digest
of the config it belongs to: a truncated, altered or foreign checkpoint is detected, reported and never
used (the previous one is tried next, then a fresh start), and the report lands in ``run_events``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import socket
import tempfile
import traceback
from pathlib import Path

from algorithms.config import Config
from bench.run.engine import NoSpace, is_disk_full
from bench.run.grid import RunSpec, package_versions

# -- checkpoints -------------------------------------------------------------------------------
CHECKPOINT_FORMAT = 2


def checkpoint_root(db_url: str, out: str | Path) -> Path:
    """Where checkpoints live: beside a SQLite database file (``<db folder>``), else under ``out``."""
    from bench.run.engine import sqlite_file

    path = sqlite_file(db_url)
    return Path(path).parent if path else Path(out)


def run_dir(root: str | Path, run_id: str) -> Path:
    return Path(root) / "runs" / run_id


def config_digest(config: dict) -> str:
    return hashlib.sha1(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def usable_checkpoint(state: dict | None, spec: RunSpec, store) -> dict | None:
    """``state`` if it belongs to this run in this database, else None (the run starts afresh).

    A checkpoint at step S > 0 is used only when its config equals the run's and the database
    holds the evaluation row at S (a checkpoint left beside a new or different database would
    otherwise skip the evaluations up to S).
    """
    if state is None:
        return None
    step = int(state.get("counters", {}).get("step", 0))
    if config_digest(state.get("cfg") or {}) != config_digest(spec.config):
        return None  # another run's checkpoint
    if step > 0 and step not in store.metric_steps(spec.run_id):
        return None  # its evaluations are not in this database
    return state


def save_checkpoint(path: Path, state: dict) -> None:
    """Write atomically with a checksum: a temp file in the same directory, fsync, then ``os.replace``
    (the checkpoint it replaces becomes ``checkpoint.prev.pt``). A full disk raises
    :class:`~bench.run.engine.NoSpace` (``no space left on <folder>``), the checkpoints before it untouched."""
    import torch

    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    wrapper = {"format": CHECKPOINT_FORMAT, "sha256": hashlib.sha256(payload).hexdigest(),
               "config": config_digest(state.get("cfg") or {}),
               "step": int(state.get("counters", {}).get("step", 0)), "payload": payload}
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".ckpt-", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            torch.save(wrapper, f)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            os.replace(path, previous(path))
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if _disk_full(exc):  # torch's writer reports ENOSPC as "unexpected pos …", the OSError in its context
            raise NoSpace(path.parent, "writing a checkpoint") from None
        raise


def _disk_full(exc: BaseException | None) -> bool:
    """``exc`` or an exception in its chain (cause, context) is a full disk."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if is_disk_full(exc):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def previous(path: Path) -> Path:
    return path.with_name(path.stem + ".prev" + path.suffix)


def read_checkpoint(path: Path, digest: str | None = None) -> tuple[dict | None, str | None]:
    """(state, None) for a sound checkpoint; (None, why) for a corrupt or foreign one; (None, None) if absent."""
    import torch

    if not path.exists():
        return None, None
    try:
        wrapper = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - truncated or not a checkpoint at all
        return None, f"unreadable ({type(exc).__name__})"
    if not isinstance(wrapper, dict) or wrapper.get("format") != CHECKPOINT_FORMAT:
        return None, "not an overbench checkpoint of this format"
    payload = wrapper.get("payload") or b""
    if hashlib.sha256(payload).hexdigest() != wrapper.get("sha256"):
        return None, "its checksum does not match (altered or truncated)"
    if digest is not None and wrapper.get("config") != digest:
        return None, "it belongs to another config"
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=False), None
    except Exception as exc:  # noqa: BLE001
        return None, f"unreadable payload ({type(exc).__name__})"


def load_checkpoint(path: Path) -> dict | None:
    """The state in ``path`` if it is a sound checkpoint, else None."""
    return read_checkpoint(path)[0]


def remove_stale_temp_files(folder: Path) -> int:
    """Delete the ``.ckpt-*.tmp`` files a killed writer left (call only while holding the run's claim)."""
    stale = list(folder.glob(".ckpt-*.tmp")) if folder.is_dir() else []
    for f in stale:
        f.unlink(missing_ok=True)
    return len(stale)


def _resume_state(spec: RunSpec, store, path: Path) -> tuple[dict | None, list[str]]:
    """The newest usable checkpoint (latest, then previous) and what was wrong with the others."""
    problems = []
    digest = config_digest(spec.config)
    for candidate in (path, previous(path)):
        state, why = read_checkpoint(candidate, digest)
        if state is not None and usable_checkpoint(state, spec, store) is None:
            why = "its evaluation rows are not in this database"
            state = None
        if state is not None:
            return state, problems
        if why is not None:
            problems.append(f"{candidate.name}: {why}")
    return None, problems


def resume_note(logged: int, step: int, resumed: bool, problems: list[str]) -> str:
    """What a resume that does not start where the rows end says: rows logged up to ``logged``, training
    continues at ``step`` (from a checkpoint there if ``resumed``, else from scratch), ``problems`` with the
    checkpoints that were passed over."""
    text = f"progress logged up to step {logged:,}"
    if problems:
        text += "; " + "; ".join(problems)
    if resumed:
        return text + (f"; resuming from the checkpoint at step {step:,}"
                       + (" (later rows are replaced)" if logged > step else ""))
    return text + f"; no usable checkpoint: restarting from step {step:,} (later rows are replaced)"


class RunawayGuard:
    """Trainer hook: stop a run whose average |Q| since the last evaluation exceeds ``cfg.q_bound``.

    Raises :class:`algorithms.trainer.Diverged` from ``on_eval`` (before the row is written), so the run
    is marked ``diverged`` with the step and the value, like a NaN loss.
    """

    def on_eval(self, trainer, row: dict) -> None:
        from algorithms.trainer import Diverged

        bound, q = trainer.cfg.q_bound, row.get("q_mean")
        if bound and q is not None and abs(q) > bound:
            raise Diverged(trainer.step, f"runaway Q: average Q(s, a) {q:.4g} exceeds q_bound {bound:g}")


# -- executing one run (inside a worker process) -------------------------------------------------
def execute(spec: RunSpec, db_url: str, results_dir: str, events=None, wait_for_lease: bool = False) -> str:
    """Train one run to completion (or resume it); return its final status.

    ``results_dir`` is the checkpoint root (:func:`checkpoint_root`). ``events`` is an optional queue
    receiving ``(run_id, kind, step, total, last_return)`` tuples for the live view (``kind`` "note"
    carries a message in the last slot). Exceptions are caught: the run is marked ``failed`` (or
    ``diverged``) with the message and step, and the grid goes on. A run another live process holds
    is left alone (status "held"); with ``wait_for_lease`` (Ray tasks) a held run is claimed once its
    holder's lease runs out (:func:`~bench.run.leases.claim_within_lease`: a dead worker on another host).
    """
    import torch

    from algorithms.trainer import Diverged, Trainer
    from bench.measure.compute import ComputeInstrument
    from bench.measure.instruments import InstrumentConfig, OverestimationInstrument
    from bench.run.leases import (
        ClaimLost,
        Heartbeat,
        claim,
        claim_within_lease,
        new_owner,
        owner_fence,
        release,
    )
    from bench.run.storage import Store

    torch.set_num_threads(1)
    store = Store(db_url)
    cfg = Config.from_dict(spec.config)
    row = store.get_run(spec.run_id) or {}

    def emit(kind: str, step: int, ret=None) -> None:
        if events is not None:
            events.put((spec.run_id, kind, step, cfg.total_steps, ret))

    def note(step: int, message: str) -> None:
        data.log_event(spec.run_id, message)
        emit("note", step, message)

    if not row:  # the driver registers every run first: this worker sees another database
        emit("note", 0, f"run {spec.run_id} is not in the database this worker opened ({_safe_url(store.url)}) "
                        "(is --db a server every node reaches? a SQLite path is local to each machine)")
        emit("failed", 0)
        return "failed"
    owner = new_owner()
    if not (claim_within_lease if wait_for_lease else claim)(store, spec.run_id, owner):
        emit("held", int(row.get("step") or 0))
        return "held"
    data = store.fenced(owner_fence(spec.run_id, owner))  # every write of this run's data: only while we hold it
    row = store.get_run(spec.run_id) or row  # as the last holder left it
    ckpt_path, ckpt_note = choose_checkpoint(row.get("checkpoint"), run_dir(results_dir, spec.run_id) / "checkpoint.pt")
    trainer = scalars = None
    instrument = OverestimationInstrument(InstrumentConfig(  # overestimation columns in every metrics row
        expansion=cfg.instrument_every > 0, bias=cfg.instrument_every > 0, every=max(cfg.instrument_every, 1),
        reservoir_size=cfg.instrument_reservoir, bias_states=cfg.instrument_bias_states))
    compute = ComputeInstrument()  # propagations, FLOPs and phase timings (run_stats + metrics columns)
    heartbeat = Heartbeat(store, spec.run_id, owner)
    try:
        with heartbeat:
            data.mark_running(spec.run_id, host=socket.gethostname(), versions=package_versions())
            data.set_checkpoint(spec.run_id, str(ckpt_path))
            if ckpt_note:
                note(int(row.get("step") or 0), f"run {spec.run_id}: {ckpt_note}")
            removed = remove_stale_temp_files(ckpt_path.parent)
            if removed:
                note(0, f"run {spec.run_id}: removed {removed} temporary checkpoint file(s) a killed writer left")
            trainer = Trainer(cfg, spec.env, hooks=(instrument, compute, RunawayGuard()))
            state, problems = _resume_state(spec, store, ckpt_path)
            if state is not None:
                trainer.load_state_dict(state)
            logged = max(store.metric_steps(spec.run_id), default=0)
            if problems or logged > trainer.step:
                note(trainer.step, f"run {spec.run_id}: " + resume_note(logged, trainer.step, state is not None,
                                                                        problems))
            start_step = trainer.step
            compute.attach(trainer)
            if state is not None and state.get("compute"):
                compute.load_state_dict(state["compute"])  # stats cover every segment of a resumed run
            if state is not None:
                instrument.load_state_dict(state.get("instrument"), trainer)  # its reservoir, where portable
            data.truncate_metrics(spec.run_id, after_step=trainer.step)
            data.set_step(spec.run_id, trainer.step)
            if spec.tensorboard:  # live scalars; a resumed run drops the events written after its checkpoint
                from bench.measure.tensorboard import RunScalars

                scalars = RunScalars(spec.tensorboard, spec.run_id, purge_step=trainer.step or None)
            emit("start", trainer.step)

            def on_eval(step: int, row: dict) -> None:
                heartbeat.check()  # never write after another process took the run over
                data.log_metrics(spec.run_id, step, row)
                if scalars is not None:
                    scalars.write(step, row)
                save_checkpoint(ckpt_path, {**trainer.state_dict(), "compute": compute.state_dict(),
                                            "instrument": instrument.state_dict()})
                data.set_step(spec.run_id, step)
                emit("eval", step, row["eval_return"])

            trainer.train(on_eval=on_eval, on_progress=lambda step, ret: emit("progress", step, ret))
            heartbeat.check()
            if trainer.step > start_step or not store.has_run_stats(spec.run_id):
                data.log_run_stats(spec.run_id, compute.totals())
            data.mark_done(spec.run_id)
            previous(ckpt_path).unlink(missing_ok=True)  # a finished run keeps only its final checkpoint
        emit("done", trainer.step)
        return "done"
    except ClaimLost as exc:
        emit("held", trainer.step if trainer is not None else 0)
        print(f"overbench: {exc}", flush=True)
        return "held"
    except Diverged as exc:
        return _record_failure(data, spec.run_id, str(exc), "diverged", exc.step, emit)
    except NoSpace as exc:
        return _record_failure(data, spec.run_id, str(exc), "failed", trainer.step if trainer is not None else 0, emit)
    except Exception as exc:  # noqa: BLE001 - isolate the failure to this run
        message = f"{type(exc).__name__}: {exc}\n" + traceback.format_exc(limit=8)
        return _record_failure(data, spec.run_id, message, "failed", trainer.step if trainer is not None else 0, emit)
    finally:
        try:
            release(store, spec.run_id, owner)
        except NoSpace:  # the claim lapses with its lease (its owner, this process, is gone by then)
            pass
        instrument.close()
        if scalars is not None:
            scalars.close()
        if trainer is not None:
            trainer.close()


def _record_failure(data, run_id: str, message: str, status: str, step: int, emit) -> str:
    """Mark the run ``status`` (failed or diverged) through the fenced store; "held" if the run was taken over."""
    from bench.run.leases import ClaimLost

    try:
        data.mark_failed(run_id, message, status=status, step=step)
    except ClaimLost as exc:  # the new holder owns its status now
        print(f"overbench: {exc}", flush=True)
        emit("held", step)
        return "held"
    except NoSpace as exc:  # the database's disk is full: the status cannot be written (a re-run resumes it)
        emit("note", step, f"run {run_id}: {message.splitlines()[0]}; {exc}: its status is not recorded")
        status = "failed"
    emit(status, step)
    return status


def choose_checkpoint(stored: str | None, default: Path) -> tuple[Path, str | None]:
    """Where a run's checkpoint lives, and a note saying why when the run has a stored path (a resume).

    The stored path (``runs.checkpoint``) wins when a checkpoint (or its previous one) exists there: the run
    continues where it was written, whatever ``--checkpoint-dir`` says now. Otherwise ``default`` (under the
    checkpoint directory of this call): the stored path is another machine's local folder, or was moved."""
    if not stored:
        return default, None
    path = Path(stored)
    if path.exists() or previous(path).exists():
        return path, f"checkpoint from the stored path {path} (runs.checkpoint; it exists here)"
    if path == default:
        return default, None
    return default, (f"checkpoint under the checkpoint directory: {default} (the stored path {path} "
                     "does not exist here)")


def _safe_url(url: str) -> str:
    """A database URL for messages, without its password."""
    try:
        import sqlalchemy as sa

        return sa.engine.make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - only for a message
        return "?"

"""Factorise and invert disjoint subtrees of the supernode tree in forked processes.

Why processes: scipy's BLAS/LAPACK wrappers hold the GIL, and the engine's
bookkeeping (assembling fronts, extend-add, gathers) is numpy work that holds it
too, about half of the engine's time. Threads give no speed-up (measured on the
100,000-node L = 30 m survey, 2 cores: 13.6 s against 14.1 s in one thread even
with BLAS called through ctypes, which releases the GIL, and three times the
system time); two processes take 10.4 s.

How. `crlb.selinv.parallel_plan` gives groups of subtrees with about equal cost.
The process that calls the engine runs the first group and the tree's top; each
other group runs in a child forked after the symbolic work, so the child shares
the matrix's entries and the index maps with it copy-on-write and builds nothing
again. A subtree depends on the rest of the tree at its root only:

1. child: factorise its subtrees; send each root's update matrix (u x u);
2. parent: factorise its own group, add the received updates (in the children's
   order: the same arithmetic as one process), factorise the top, invert it, and
   send each child root its block S_UU of the inverse (u x u);
3. child: invert its subtrees (its factor never leaves it); send the diagonal
   node blocks of its nodes.

So only two dense blocks per subtree root, and the child's result rows, cross a
pipe, and each factor block lives in one process. The blocks go as their raw bytes
after a small pickled header (`send_blocks`), not pickled: pickling copies each
one twice, 0.2-0.8 s for a 32 MB block on the 100,000-node L = 100 m survey
(measured), while both processes wait. If a child fails or dies (out of memory,
killed), the parent does that group's work itself and warns; a Cholesky breakdown
in any group is raised as in one process (the lowest supernode's). Used where
`crlb.parallel.fork_available` (Linux, where OpenBLAS and glibc's allocator are
fork-safe); elsewhere the engine runs in one process.

Why not `crlb.parallel`'s map: its tasks are independent calls whose arguments and
results are pickled, while a child here is one step of a two-way exchange (its updates
up, its blocks of S down, the parent working in between), needs the engine's state as
the parent holds it (shared copy-on-write: pickling it would copy the matrix), and
streams raw blocks. It uses the module's fork pieces (`fork_available`, `start_forked`,
`stop_process`).
"""
from __future__ import annotations

import multiprocessing
import warnings
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

import numpy as np

from .allocation import return_free_pages
from .breakdown import FactorBreakdown
from .parallel import start_forked, stop_process


@dataclass
class _Worker:
    roots: list
    process: BaseProcess
    conn: Connection
    inline: bool = False                      # the parent factorised this group itself
    failure: str = ""
    started: bool = True
    fronts: list = field(default_factory=list)   # the roots' blocks of S, kept until the child's result is in


def _child(engine, roots: list, conn) -> None:
    """Body of a forked worker: factorise, send the roots' updates, receive the roots'
    blocks of S, invert, send the diagonal blocks."""
    try:
        supernodes = engine.subtree_supernodes(roots)
        engine.factor_all(supernodes)
        send_blocks(conn, "updates", [(r, engine.root_update(r)) for r in roots])
        message = conn.recv()
        if message[0] != "fronts":
            return
        engine.given.update({r: G for r, G in receive_blocks(conn, message[1]) if G is not None})
        engine.select_all(supernodes[::-1])
        conn.send(("cov", [(a, b, engine.cov[a:b]) for a, b in engine.node_ranges(roots)]))
    except FactorBreakdown as exc:
        conn.send(("breakdown", exc.supernode, exc.nodes, exc.pivot))
    except BaseException as exc:              # reported to the parent, which does the work itself
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def send_blocks(conn: Connection, tag: str, items: list) -> None:
    """Send (key, float array or None) items: a pickled header of keys and shapes, then
    each array's bytes in Fortran order, straight from the array's memory."""
    arrays = [None if a is None else np.asfortranarray(a, dtype=float) for _, a in items]
    conn.send((tag, [(key, None if a is None else a.shape) for (key, _), a in zip(items, arrays)]))
    for a in arrays:
        if a is not None and a.size:
            conn.send_bytes(_bytes_of(a))


def receive_blocks(conn: Connection, header: list) -> list:
    """The (key, array or None) items of `send_blocks`, after its header was received.
    Raises EOFError if the sender ended before every block arrived."""
    items = []
    for key, shape in header:
        a = None if shape is None else np.empty(shape, order="F")
        if a is not None and a.size and conn.recv_bytes_into(_bytes_of(a)) != a.nbytes:
            raise EOFError(f"block of {key!r} arrived short")
        items.append((key, a))
    return items


def _bytes_of(a: np.ndarray) -> memoryview:
    """The bytes of a Fortran-contiguous array, as a writable view when the array is."""
    return a.reshape(-1, order="F").data.cast("B")


def _receive(worker: _Worker, expected: str, blocks: bool = False):
    """The worker's next message if it is `expected`, else None (the failure is noted);
    with `blocks`, the items `send_blocks` sent under that header."""
    try:
        message = worker.conn.recv()
        if message[0] == expected and blocks:
            return receive_blocks(worker.conn, message[1])
    except (EOFError, OSError) as exc:
        worker.failure = f"worker process ended ({type(exc).__name__}, exit code {worker.process.exitcode})"
        return None
    if message[0] == "breakdown":
        raise FactorBreakdown(message[1], message[2], message[3])
    if message[0] != expected:
        worker.failure = message[1] if message[0] == "error" else f"unexpected message {message[0]!r}"
        return None
    return message[1]


def run_forked(engine, groups: list, top: list) -> None:
    """Run `engine` (a `crlb.selinv` engine set up for one matrix) over `groups` of
    subtree roots, groups[0] and the `top` supernodes in this process and every
    other group in a forked child."""
    context = multiprocessing.get_context("fork")
    workers: list[_Worker] = []
    breakdowns: list[FactorBreakdown] = []
    return_free_pages()                       # free heap pages must not be shared with the children
    try:
        for roots in groups[1:]:
            parent_end, child_end = context.Pipe()
            process = context.Process(target=_child, args=(engine, roots, child_end), daemon=True,
                                      name="crlb-subtrees")
            worker = _Worker(roots, process, parent_end)
            failure = start_forked(process)
            if failure:
                worker.failure = f"could not start: {failure}"
                worker.started = False
            child_end.close()
            workers.append(worker)
        own = engine.subtree_supernodes(groups[0])
        try:
            engine.factor_all(own)
        except FactorBreakdown as exc:
            breakdowns.append(exc)
        for w in workers:
            try:
                updates = _receive(w, "updates", blocks=True) if w.started else None
            except FactorBreakdown as exc:
                breakdowns.append(exc)
                continue
            if updates is None:               # the parent factorises the group (before the top needs it)
                _warn(w)
                w.inline = True
                engine.factor_all(engine.subtree_supernodes(w.roots))
                continue
            for r, C in updates:
                if C is not None:
                    engine.pending[engine.par[r]].append((r, C))
        if breakdowns:
            raise min(breakdowns, key=lambda e: e.supernode)
        engine.factor_all(top)
        engine.select_all(top[::-1])
        for w in workers:
            if not w.inline:
                w.fronts = [(r, engine.root_front(r)) for r in w.roots]
                try:
                    send_blocks(w.conn, "fronts", w.fronts)
                except OSError:
                    w.failure = "worker process ended before the inversion"
        engine.select_all(own[::-1])
        for w in workers:
            if not w.inline and not w.failure:
                blocks = _receive(w, "cov")
                if blocks is not None:
                    for a, b, block in blocks:
                        engine.cov[a:b] = block
                    continue
            if not w.inline:                  # lost after the top: factorise again, its updates not needed
                _warn(w)
                engine.given.update({r: G for r, G in w.fronts if G is not None})
                engine.refactor(w.roots)
            engine.select_all(engine.subtree_supernodes(w.roots)[::-1])
    finally:
        for w in workers:
            w.conn.close()
            if w.started:
                stop_process(w.process)


def _warn(w: _Worker) -> None:
    warnings.warn(f"crlb: a subtree worker process failed ({w.failure or 'no reply'}); its part of the "
                  f"factorisation runs in the main process instead (slower, same result)",
                  RuntimeWarning, stacklevel=3)

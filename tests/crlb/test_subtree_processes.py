"""Subtrees factorised and inverted in forked processes (crlb.subtree_processes):
the same numbers as one process, bit for bit, and the same errors; a worker that
dies or fails is replaced by the main process with a warning."""
from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp

import crlb.parallel as parallel
import crlb.selinv as selinv
import crlb.subtree_processes as subtree_processes
from crlb import (
    SensorModel,
    SingularInformationError,
    boustrophedon,
    fisher_information,
    node_covariances,
    planned_graph,
)
from crlb.marginals import _choose_tree
from crlb.node_blocks import node_blocks

pytestmark = pytest.mark.skipif(not parallel.fork_available(), reason="subtree processes need fork (Linux)")


@pytest.fixture(scope="module")
def square_J() -> sp.csc_matrix:
    """A square survey (12 m lines, 0.5 m apart), world-frame camera: about 1,300 nodes."""
    model = SensorModel()
    states = boustrophedon(0.3, 0.5, 1300, line_length=12.0)
    return fisher_information(planned_graph(states, model), model).tocsc()


@pytest.fixture
def always_parallel(monkeypatch):
    """Split the tree into subtree processes whatever its cost (normally from 2 GFlop)."""
    monkeypatch.setattr(selinv, "PARALLEL_FROM_FLOPS", 0.0)


def dense_blocks(J: sp.spmatrix) -> np.ndarray:
    S = np.linalg.inv(J.toarray())
    idx = np.arange(S.shape[0] // 3)[:, None] * 3 + np.arange(3)
    return S[idx[:, :, None], idx[:, None, :]]


@pytest.mark.e2e
def test_workers_give_the_same_numbers_bit_for_bit(square_J, always_parallel):
    stats: dict = {}
    C2 = node_covariances(square_J, workers=2, ordering="dissection", stats=stats)
    assert stats["workers"] == 2
    C1 = node_covariances(square_J, workers=1, ordering="dissection")
    assert np.array_equal(C1, C2)
    R = dense_blocks(square_J)
    assert np.max(np.abs(C2 - R).max(axis=(1, 2)) / np.abs(R).max(axis=(1, 2))) < 1e-8


@pytest.mark.e2e
def test_three_workers_and_body_frame(always_parallel):
    model = SensorModel(camera_frame="body")
    J = fisher_information(planned_graph(boustrophedon(0.3, 0.5, 700, line_length=8.0), model), model)
    stats: dict = {}
    C3 = node_covariances(J, workers=3, ordering="dissection", stats=stats)
    assert stats["workers"] == 3
    assert np.array_equal(C3, node_covariances(J, workers=1, ordering="dissection"))


def test_parallel_plan_partitions_the_tree(square_J, always_parallel):
    tree = _choose_tree(node_blocks(square_J)[0].graph, 2, "dissection")
    groups, top = selinv.parallel_plan(tree, 2, 2)
    assert len(groups) == 2
    first = selinv.subtree_sums(tree.parent, np.zeros(tree.n_supernodes))[2]
    owner = np.full(tree.n_supernodes, -1)
    for w, roots in enumerate(groups):
        for r in roots:
            assert np.all(owner[first[r]:r + 1] == -1)          # subtrees are disjoint
            owner[first[r]:r + 1] = w
    assert np.array_equal(owner < 0, top)                        # the top is everything else
    par = tree.parent
    assert np.all(top[par[top & (par >= 0)]])                    # the top is closed upwards
    p, u = (x.astype(float) for x in tree.sizes(2))
    cost = p ** 3 + 4 * p * p * u + 3 * u * u * p + selinv.CALL_FLOPS
    loads = [cost[owner == w].sum() for w in range(2)]
    assert min(loads) > 0.5 * max(loads)                         # balanced within a factor 2


def test_small_graphs_stay_in_one_process(square_J):
    stats: dict = {}
    node_covariances(square_J, stats=stats)                      # far below PARALLEL_FROM_FLOPS
    assert stats["workers"] == 1


def _dies_at_once(engine, roots, conn):
    os._exit(7)


def _dies_after_updates(engine, roots, conn):
    supernodes = engine.subtree_supernodes(roots)
    engine.factor_all(supernodes)
    subtree_processes.send_blocks(conn, "updates", [(r, engine.root_update(r)) for r in roots])
    conn.recv()
    os._exit(7)


def _dies_within_the_updates(engine, roots, conn):
    supernodes = engine.subtree_supernodes(roots)
    engine.factor_all(supernodes)
    conn.send(("updates", [(r, (3, 3)) for r in roots]))     # the header, then no block
    os._exit(7)


def _reports_an_error(engine, roots, conn):
    conn.send(("error", "MemoryError: simulated"))
    conn.close()


@pytest.mark.e2e
@pytest.mark.parametrize("child", [_dies_at_once, _dies_after_updates, _dies_within_the_updates,
                                   _reports_an_error])
def test_a_failed_worker_is_replaced_by_the_main_process(square_J, always_parallel, monkeypatch, child):
    reference = node_covariances(square_J, workers=1, ordering="dissection")
    monkeypatch.setattr(subtree_processes, "_child", child)
    with pytest.warns(RuntimeWarning, match="subtree worker process failed"):
        C = node_covariances(square_J, workers=2, ordering="dissection")
    assert np.array_equal(C, reference)


def _first_node_of(tree, root) -> int:
    first = selinv.subtree_sums(tree.parent, np.zeros(tree.n_supernodes))[2]
    return int(tree.order[tree.starts[first[root]]])


@pytest.mark.e2e
@pytest.mark.parametrize("broken", [{"worker": 0}, {"worker": 2}, {"worker": 2, "main": 0},
                                    {"worker": 0, "main": 2}])
def test_breakdown_in_a_worker_names_the_same_nodes(square_J, always_parallel, broken):
    """A node made indefinite (its x: dof 0, its theta: dof 2) inside the worker's or the
    main process's subtrees: the same error as one process. Where both parts break, the
    position part's, whichever process met which."""
    tree = _choose_tree(node_blocks(square_J)[0].graph, 2, "dissection")
    groups, _ = selinv.parallel_plan(tree, 2, 2)
    where = {"main": _first_node_of(tree, groups[0][0]), "worker": _first_node_of(tree, groups[1][0])}
    J = square_J.tolil()
    for place, dof in broken.items():                      # dof 0: x (position part), 2: theta (heading)
        i = 3 * where[place] + dof
        J[i, i] = 1e-9 * J[i, i]
    J = J.tocsc()
    errors = []
    for workers in (1, 2):
        with pytest.raises(SingularInformationError) as exc:
            node_covariances(J, workers=workers, ordering="dissection")
        errors.append(exc.value.nodes)
    position = [place for place, dof in broken.items() if dof == 0]
    expected = where[position[0]] if position else where["worker"]
    assert expected in errors[0]
    assert np.array_equal(errors[0], errors[1])


def test_workers_must_be_positive(square_J):
    wrong: list[Any] = [0, -1, 1.5, True]      # not positive ints, on purpose: checked at run time
    for bad in wrong:
        with pytest.raises(ValueError, match="workers"):
            node_covariances(square_J, workers=bad)


@pytest.mark.e2e
def test_a_worker_that_cannot_start_is_replaced(square_J, always_parallel, monkeypatch):
    """fork failing (EAGAIN, out of memory): the main process does that group's work."""
    reference = node_covariances(square_J, workers=1, ordering="dissection")

    def no_fork(self):
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr("multiprocessing.process.BaseProcess.start", no_fork)
    with pytest.warns(RuntimeWarning, match="could not start"):
        C = node_covariances(square_J, workers=2, ordering="dissection")
    assert np.array_equal(C, reference)


def test_no_workers_inside_a_daemonic_process(monkeypatch):
    import multiprocessing

    monkeypatch.setattr(multiprocessing.current_process(), "_config",
                        {**vars(multiprocessing.current_process())["_config"], "daemon": True})
    assert not parallel.fork_available()


def test_factor_over_budget_stays_in_one_process(square_J, always_parallel):
    """Where subtrees are factorised twice to fit the memory budget, memory is what binds:
    one process, not two holding a chain of the largest fronts each."""
    from crlb.marginals import _memory_plan

    tree = _choose_tree(node_blocks(square_J)[0].graph, 2, "dissection")
    need = _memory_plan(tree, 2)
    budget = int(max(need["minimum"] * 1.01, 0.3 * need["factor"]))
    stats: dict = {}
    C = node_covariances(square_J, workers=2, ordering="dissection", max_block_bytes=budget, headings=False,
                         stats=stats)
    assert stats["recomputed"] and stats["workers"] == 1
    assert np.array_equal(C, node_covariances(square_J, workers=1, ordering="dissection",
                                              max_block_bytes=budget, headings=False), equal_nan=True)


def test_blocks_cross_a_pipe_as_they_were():
    import multiprocessing

    a, b = multiprocessing.Pipe()
    rng = np.random.default_rng(3)
    F = np.asfortranarray(rng.standard_normal((5, 4)))
    C = rng.standard_normal((3, 3))                      # C order: sent as its Fortran copy
    items = [(1, F), (2, None), (3, np.zeros((0, 0))), (4, C)]
    subtree_processes.send_blocks(a, "fronts", items)
    tag, header = b.recv()
    got = subtree_processes.receive_blocks(b, header)
    assert tag == "fronts" and [k for k, _ in got] == [1, 2, 3, 4]
    assert np.array_equal(got[0][1], F) and got[0][1].flags.f_contiguous
    assert got[1][1] is None and got[2][1].shape == (0, 0)
    assert np.array_equal(got[3][1], C)


def test_a_block_cut_short_is_an_end_of_stream():
    import multiprocessing

    a, b = multiprocessing.Pipe()
    a.send(("updates", [(7, (2, 2))]))
    a.close()
    tag, header = b.recv()
    with pytest.raises(EOFError):
        subtree_processes.receive_blocks(b, header)

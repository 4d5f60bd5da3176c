"""crlb.metis_process: the order from the forked child is METIS's own, whatever happens to
the child; an analysis that stops early leaves no child behind."""
from __future__ import annotations

import multiprocessing
import os

import numpy as np
import pytest

import crlb.metis_process as metis_process
from crlb import PoseGraph, SensorModel, UnboundedNodesError, fisher_information, node_covariances, planned_graph
from crlb.node_blocks import node_blocks
from crlb.ordering import nested_dissection_order
from crlb.sensors import DEG
from crlb.survey import boustrophedon


@pytest.fixture
def graph():
    model = SensorModel()
    g = planned_graph(boustrophedon(0.3, 0.5, 400, line_length=6.0), model)
    return node_blocks(fisher_information(g, model))[0].graph


def test_the_child_sends_metis_own_order(graph, monkeypatch):
    monkeypatch.setattr(metis_process, "FORK_FROM_NNZ", 0)
    pending = metis_process.PendingOrder(graph)
    assert pending.in_child and multiprocessing.active_children()      # it did fork
    np.testing.assert_array_equal(pending.result(), nested_dissection_order(graph))
    assert not multiprocessing.active_children()


def _dies(graph, conn):
    os._exit(3)


def test_a_failed_child_is_replaced_by_the_same_order_here(graph, monkeypatch):
    monkeypatch.setattr(metis_process, "FORK_FROM_NNZ", 0)
    monkeypatch.setattr(metis_process, "_child", _dies)
    pending = metis_process.PendingOrder(graph)
    assert pending.in_child
    np.testing.assert_array_equal(pending.result(), nested_dissection_order(graph))
    assert not multiprocessing.active_children()


def test_a_fork_that_fails_gives_the_order_here(graph, monkeypatch):
    def no_fork(self):
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(metis_process, "FORK_FROM_NNZ", 0)
    monkeypatch.setattr("multiprocessing.process.BaseProcess.start", no_fork)
    pending = metis_process.PendingOrder(graph)
    assert not pending.in_child
    np.testing.assert_array_equal(pending.result(), nested_dissection_order(graph))


def test_small_graphs_do_not_fork(graph):
    pending = metis_process.PendingOrder(graph)           # under FORK_FROM_NNZ
    assert not pending.in_child
    np.testing.assert_array_equal(pending.result(), nested_dissection_order(graph))


def test_an_analysis_stopped_by_an_error_ends_its_child(monkeypatch):
    monkeypatch.setattr(metis_process, "FORK_FROM_NNZ", 0)
    model = SensorModel()
    s = np.column_stack([np.arange(30) * 0.3, np.zeros(30), np.zeros(30)])
    e = np.stack([np.arange(29), np.arange(1, 30)], axis=1)
    e = e[e[:, 0] != 14]                                   # two chains: the second is not anchored
    g = PoseGraph(s, e, np.tile(1e-4 * np.eye(2), (len(e), 1, 1)), np.full(30, DEG))
    with pytest.raises(UnboundedNodesError):
        node_covariances(fisher_information(g, model), ordering="dissection")
    assert not multiprocessing.active_children()

"""crlb.linked_covariances against a dense inverse of J (test reference), both camera frames,
with supernodes of one node and of many (so that pairs meet in S_PP and in S_UP)."""
from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

import crlb.cholesky as cholesky
from crlb import PoseGraph, SensorModel, boustrophedon, fisher_blocks, fisher_information, planned_graph
from crlb.linked_covariances import NotInPatternError, linked_covariances
from crlb.marginals import SingularInformationError


def graph_and_model(frame: Literal["world", "body"]) -> tuple[PoseGraph, SensorModel]:
    model = SensorModel(camera_frame=frame)
    rng = np.random.default_rng(7)
    g = planned_graph(boustrophedon(0.3, 0.5, 60, line_length=3.0), model)
    keep = rng.random(len(g.camera_links)) < 0.6
    sigma = rng.uniform(0.5, 3.0, (int(keep.sum()), 2)) * np.pi / 180
    return g.with_camera_links(g.camera_links[keep], sigma), model


@pytest.mark.parametrize("min_dofs", [1, 48])
@pytest.mark.parametrize("frame", ["world", "body"])
def test_pair_blocks_equal_dense_inverse(frame: Literal["world", "body"], min_dofs: int, monkeypatch) -> None:
    monkeypatch.setattr(cholesky, "MIN_SUPERNODE_DOFS", min_dofs)
    g, model = graph_and_model(frame)
    S = np.linalg.inv(fisher_information(g, model).toarray())
    pairs = np.vstack([g.odometry_edges, g.camera_links[:, ::-1], g.camera_links])   # both orders
    pattern, values = fisher_blocks(g, model)
    diag, blocks = linked_covariances(pattern, values, pairs)
    idx = lambda i: slice(3 * i, 3 * i + 3)
    want = np.array([S[idx(i), idx(j)] for i, j in pairs])
    scale = np.abs(want).max()
    np.testing.assert_allclose(blocks, want, rtol=0, atol=1e-9 * scale)
    want_diag = np.array([S[idx(i), idx(i)] for i in range(g.n_nodes)])
    np.testing.assert_allclose(diag, want_diag, rtol=1e-9, atol=1e-12 * np.abs(want_diag).max())


def test_unlinked_pair_and_singular_information_are_refused() -> None:
    g, model = graph_and_model("body")
    pattern, values = fisher_blocks(g, model)
    linked = {tuple(p) for p in np.vstack([g.odometry_edges, g.camera_links]).tolist()}
    far = next((0, j) for j in range(g.n_nodes - 1, 0, -1) if (0, j) not in linked)
    with pytest.raises(NotInPatternError):
        linked_covariances(pattern, values, np.array([far]))
    lone = PoseGraph(g.states, g.odometry_edges[1:], g.odometry_cov[1:], np.full(g.n_nodes, np.inf))
    pattern, values = fisher_blocks(lone, model)         # node 1's position: nothing ties it
    with pytest.raises(SingularInformationError):
        linked_covariances(pattern, values, lone.odometry_edges)

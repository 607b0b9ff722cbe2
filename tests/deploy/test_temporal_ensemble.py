"""Temporal ensembling of overlapping chunks: each step's command is the exp(-m i)-weighted mean
of every chunk's prediction of it, oldest first (ACT)."""

from __future__ import annotations

import numpy as np
import pytest

from swim_deploy.temporal_ensemble import TemporalEnsemble


def test_a_step_gets_the_weighted_mean_of_every_chunk_that_predicts_it_oldest_weighted_most():
    ens = TemporalEnsemble(decay=0.5)
    old = np.full((4, 2), 1.0)
    new = np.full((4, 2), 3.0)
    ens.add(0, old)
    ens.add(2, new)
    np.testing.assert_allclose(ens.command(1), [1.0, 1.0])  # only the old chunk reaches step 1
    w = np.exp(-0.5 * np.arange(2))
    np.testing.assert_allclose(ens.command(2), [(w[0] * 1 + w[1] * 3) / w.sum()] * 2)
    np.testing.assert_allclose(ens.command(4), [3.0, 3.0])  # the old chunk ended at step 3


def test_decay_zero_is_the_plain_mean_and_a_single_chunk_is_itself():
    ens = TemporalEnsemble(decay=0.0)
    chunk = np.arange(10.0).reshape(5, 2)
    ens.add(0, chunk)
    np.testing.assert_allclose(ens.command(3), chunk[3])
    ens.add(1, chunk + 2.0)
    ens.add(2, chunk + 4.0)
    # step 2: rows 2, 1, 0 of the three chunks: (4,5), (2+2,3+2), (0+4,1+4) -> mean (4, 5)
    np.testing.assert_allclose(ens.command(2), [4.0, 5.0])


def test_bad_use_is_refused_by_name():
    with pytest.raises(ValueError, match="decay"):
        TemporalEnsemble(decay=-0.1)
    with pytest.raises(ValueError, match="decay"):
        TemporalEnsemble(decay=float("nan"))
    ens = TemporalEnsemble(decay=0.1)
    with pytest.raises(ValueError, match="non-empty"):
        ens.add(0, np.zeros((0, 2)))
    ens.add(5, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="time order"):
        ens.add(4, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="step 9"):
        ens.command(9)

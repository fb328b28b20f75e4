"""allvars: particle storage follows the option set (fields of options that are off have no rows)."""

import types

import numpy as np
import pytest

from configs import full_config
from pygadget2.allvars import OPTIONAL_FIELDS, Particles


def test_fields_of_options_that_are_off_have_no_rows_and_survive_reordering():
    cfg = full_config(FLEXSTEPS=True)
    P = Particles.empty(5, np.float32, np.uint32, cfg)
    assert P.grav_pm.shape == (0, 3) and P.grav_accel_direct.shape == (0, 3)
    assert P.aphys_old.shape == (0,) and P.flex_step_grp.shape == (5,)
    P.id[:] = [10, 11, 12, 13, 14]
    P.flex_step_grp[:] = [0, 1, 2, 3, 4]
    order = np.array([4, 2, 0, 1, 3])
    P.reorder(order)
    assert list(P.id) == [14, 12, 10, 11, 13] and list(P.flex_step_grp) == [4, 2, 0, 1, 3]
    assert P.grav_pm.shape == (0, 3)
    sub = P.take(np.array([True, False, True, False, False]))
    assert list(sub.id) == [14, 10] and sub.aphys_old.shape == (0,)


def test_without_an_option_set_every_field_has_rows():
    P = Particles.empty(3)
    for name in OPTIONAL_FIELDS:
        assert getattr(P, name).shape[0] == 3


def test_keep_and_append_fills_an_empty_rank_and_keeps_fields_of_options_off_empty():
    """A rank that holds no particle yet (more ranks than particles) receives records: the
    fields of options that are off are not in the records and keep no rows; on a rank with
    particles a missing field is an error."""
    cfg = full_config()  # PMGRID, FORCETEST, FLEXSTEPS, PSEUDOSYMMETRIC off
    source = Particles.empty(3, cfg=cfg)
    source.pos[:] = np.arange(9, dtype=np.float32).reshape(3, 3)
    source.id[:] = [7, 8, 9]
    records = source.pack(np.arange(3), Particles.empty(1, cfg=cfg).record_dtype())
    empty = Particles.empty(0, cfg=cfg)
    empty.keep_and_append(np.zeros(0, np.int64), records)
    assert empty.n == 3 and empty.pos.tobytes() == source.pos.tobytes() and list(empty.id) == [7, 8, 9]
    assert empty.grav_pm.shape[0] == 0
    holder = Particles.empty(2)  # every field has rows: the records lack grav_pm
    with pytest.raises(ValueError, match="grav_pm"):
        holder.keep_and_append(np.arange(2), records)


def test_keep_and_append_equals_take_then_concatenate_for_the_exchanges_orders():
    """The rows the particle exchange keeps (the last particles moved into the gaps of those
    sent, as domain.removal_plan orders them) followed by the received ones: the same rows as
    `take(kept)` then `concatenate`, every field."""
    from pygadget2.domain import removal_plan

    cfg = full_config()
    rng = np.random.default_rng(11)
    n, n_gas = 40, 25
    P = Particles.empty(n, cfg=cfg)
    P.pos[:] = rng.random((n, 3))
    P.id[:] = np.arange(100, 100 + n)
    P.type[:] = np.where(np.arange(n) < n_gas, 0, 1)
    dest = rng.integers(0, 2, n).astype(np.int64)
    arriving = Particles.empty(4, cfg=cfg)
    arriving.pos[:] = rng.random((4, 3))
    arriving.id[:] = [1, 2, 3, 4]
    records = arriving.pack(np.arange(4), P.record_dtype())
    for sphflag in (True, False):
        sent, kept, _ = removal_plan(P.type, dest, 1, sphflag, 6, n_gas)
        assert sent.shape[0] == 6 and not np.array_equal(kept, np.arange(kept.shape[0]))
        expected = P.take(kept).concatenate(arriving)
        got = P.take(np.arange(n))
        got.keep_and_append(kept, records)
        for name in P.fields():
            assert getattr(got, name).tobytes() == getattr(expected, name).tobytes(), name


def test_permuted_rows_threaded_gather_equals_fancy_indexing():
    from pygadget2.allvars import PARALLEL_GATHER_MIN, permuted_rows

    rng = np.random.default_rng(5)
    n = PARALLEL_GATHER_MIN + 17
    order = rng.permutation(n).astype(np.int64)
    for array in (rng.random((n, 3)).astype(np.float32), rng.integers(0, 2**40, n).astype(np.uint64),
                  rng.random(n), np.arange(n, dtype=np.int32)):
        out = permuted_rows(array, order)
        assert out.dtype == array.dtype and out.shape == array.shape
        assert np.array_equal(out, array[order])
    small = np.arange(10.0)
    assert np.array_equal(permuted_rows(small, np.arange(10)[::-1].copy()), small[::-1])

"""Files written by pygadget2 load in real clients (pynbody, yt: `pip install .[clients]`) with the
same counts, positions and IDs as GADGET-2's own files.  Skipped when the packages are absent."""

import os

import numpy as np
import pytest

from pygadget2 import snapformat as sf



def _reference(shared_dir, fmt):
    path = os.path.join(shared_dir, "reference/runs/galaxy_fmt%d/output/snapshot_001" % fmt)
    return path + (".hdf5" if fmt == 3 else "")


def _ours(shared_dir, tmp_path, fmt):
    """pygadget2's file of the same snapshot in format `fmt`, made from the format-1 reference."""
    src = sf.read_snapshot(_reference(shared_dir, 1))
    (name,) = sf.write_snapshot(src, tmp_path / "ours", fmt=fmt)
    return name


@pytest.mark.parametrize("fmt", [1, 2, 3])
def test_pynbody_loads_our_files_like_gadgets(shared_dir, tmp_path, fmt):
    pynbody = pytest.importorskip("pynbody")
    theirs = pynbody.load(_reference(shared_dir, fmt))
    ours = pynbody.load(_ours(shared_dir, tmp_path, fmt))
    assert len(ours) == len(theirs) == 60000
    assert [len(ours[f]) for f in ours.families()] == [len(theirs[f]) for f in theirs.families()]
    np.testing.assert_array_equal(np.asarray(ours["iord"]), np.asarray(theirs["iord"]))
    np.testing.assert_array_equal(np.asarray(ours["pos"]), np.asarray(theirs["pos"]))
    np.testing.assert_array_equal(np.asarray(ours["vel"]), np.asarray(theirs["vel"]))


@pytest.mark.parametrize("fmt", [1, 3])
def test_yt_loads_our_files_like_gadgets(shared_dir, tmp_path, fmt):
    yt = pytest.importorskip("yt")
    yt.set_log_level(40)
    box = [[-1000.0, 1000.0]] * 3  # the galaxy run is not periodic (BoxSize 0)

    def load(path):
        ad = yt.load(path, bounding_box=box).all_data()
        return ad["all", "particle_index"].d, ad["all", "particle_position"].d

    ids_t, pos_t = load(_reference(shared_dir, fmt))
    ids_o, pos_o = load(_ours(shared_dir, tmp_path, fmt))
    assert len(ids_o) == len(ids_t) == 60000
    order_t, order_o = np.argsort(ids_t), np.argsort(ids_o)
    np.testing.assert_array_equal(ids_o[order_o], ids_t[order_t])
    np.testing.assert_array_equal(pos_o[order_o], pos_t[order_t])

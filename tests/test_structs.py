"""C struct sizes (pygadget2/structs.py) against formats.md §7 and logs.md §7.1 item 5."""

import pytest

from configs import full_config
from pygadget2.structs import STRUCTS, sizeof

ALL_FLAGS = full_config(DOUBLEPRECISION=True, PMGRID=128, FORCETEST=0.1, FLEXSTEPS=True,
                        PSEUDOSYMMETRIC=True, LONGIDS=True, UNEQUALSOFTENINGS=True,
                        ADAPTIVE_GRAVSOFT_FORGAS=True)
NONE = full_config()


@pytest.mark.parametrize("name,size", [
    ("particle_data", 68), ("sph_particle_data", 84), ("NODE", 48), ("extNODE", 16),
    ("DomainNODE", 28), ("gravdata_index", 12), ("gravdata_in", 16), ("densdata_in", 36),
    ("densdata_out", 28), ("hydrodata_in", 60), ("hydrodata_out", 20)])
def test_default_sizes(name, size):
    assert sizeof(name, NONE) == size


@pytest.mark.parametrize("name,size", [
    ("particle_data", 176), ("sph_particle_data", 168), ("NODE", 88), ("extNODE", 32),
    ("DomainNODE", 64)])
def test_all_options_sizes(name, size):
    assert sizeof(name, ALL_FLAGS) == size


def test_single_flag_sizes():
    assert sizeof("particle_data", full_config(PMGRID=128)) == 80
    assert sizeof("DomainNODE", full_config(UNEQUALSOFTENINGS=True)) == 32
    assert sizeof("gravdata_in", full_config(UNEQUALSOFTENINGS=True)) == 20
    # LONGIDS alone: 8-byte ID at offset 48, then 3 ints + GravCost = 72 (multiple of 8)
    assert sizeof("particle_data", full_config(LONGIDS=True)) == 72
    # DOUBLEPRECISION hydrodata_in: 12 doubles + 3 ints = 108, padded to 112
    assert sizeof("hydrodata_in", full_config(DOUBLEPRECISION=True)) == 112


def test_default_commbuffer_capacities():
    # logs.md §7.1 item 5, BufferSize 5 → 119156 / 40960 / 32768 / 32768
    b = 5 * 1024 * 1024
    grav = b // (sizeof("gravdata_index", NONE) + 2 * sizeof("gravdata_in", NONE))
    assert grav - (grav & 1) == 119156
    assert b // (2 * sizeof("densdata_in", NONE) + 2 * sizeof("densdata_out", NONE)) == 40960
    assert b // (2 * sizeof("hydrodata_in", NONE) + 2 * sizeof("hydrodata_out", NONE)) == 32768


def test_every_struct_known_and_unknown_refused():
    for name in STRUCTS:
        assert sizeof(name, ALL_FLAGS) >= sizeof(name, NONE) > 0
    with pytest.raises(KeyError):
        sizeof("io_header", NONE)

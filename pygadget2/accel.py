"""Force computation of one step: GADGET-2's `accel.c` (`compute_accelerations`)
(spec: algorithms.md §12.2 item 4; logs.md §7.2 items 4–8).

Order as in GADGET-2: [PM step: long-range force, `longrange.long_range_force`, time to the
cpu counter PM] -> tree gravity (the tree driver repeats the walk at Ti_Current == 0 with the
relative criterion) -> [pygadget2's external potential, :mod:`external`] -> [FORCETEST
direct sums] -> [gas: density, hmax update, hydro force].
"""

from .endrun import EndRun
from .logs import print_root



def compute_accelerations(run) -> None:
    from . import gravtree

    print_root(run, "Start force computation...\n")
    if run.cfg.PMGRID and run.state.pm_ti_endstep == run.state.ti_current:
        from .longrange import long_range_force

        t0 = run.second()
        long_range_force(run)
        run.state.cpu["PM"] += run.second() - t0
    gravtree.gravity_tree(run)  # repeats the walk at Ti_Current == 0 with criterion 1; times CPU_Gravity
    if run.external is not None:  # the user guide's place for a fixed potential
        run.external.add_accelerations(run)
    if run.cfg.FORCETEST:
        from . import gravtree_forcetest

        gravtree_forcetest.gravity_forcetest(run)
    if run.state.tot_n_gas > 0:
        sph_forces(run)
    print_root(run, "force computation done.\n")


def sph_forces(run) -> None:
    """accel.c's gas block: density (CPU_Hydro), force_update_hmax (CPU_Predict), hydro force
    (CPU_Hydro)."""
    from . import density, forcetree, hydra

    cpu = run.state.cpu
    second = run.second
    print_root(run, "Start density computation...\n")
    t0 = second()
    density.density(run)
    t1 = second()
    cpu["Hydro"] += t1 - t0
    forcetree.update_hmax_all(run.tree, run.SphP.hsml, run.comm)
    t2 = second()
    cpu["Predict"] += t2 - t1
    print_root(run, "Start hydro-force computation...\n")
    hydra.hydro_force(run)
    cpu["Hydro"] += second() - t2

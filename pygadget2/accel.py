"""Force computation of one step: GADGET-2's `accel.c` (`compute_accelerations`)
(spec: algorithms.md §12.2 item 4; logs.md §7.2 items 4–8).

Order as in GADGET-2: [PM step: long-range force, `longrange.long_range_force`, time to the
cpu counter PM] -> tree gravity (the tree driver repeats the walk at Ti_Current == 0 with the
relative criterion) -> [FORCETEST direct sums] -> [gas: density, hmax update, hydro force].
SPH is a later issue; a run that needs it stops at start-up with a clear message (`init`).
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
    if run.cfg.FORCETEST:
        from . import gravtree_forcetest

        gravtree_forcetest.gravity_forcetest(run)
    if run.state.tot_n_gas > 0:
        raise EndRun(1, "pygadget2: SPH (density and hydro forces) is not implemented yet.\n")
    print_root(run, "force computation done.\n")

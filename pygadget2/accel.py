"""Force computation of one step: GADGET-2's `accel.c` (`compute_accelerations`)
(spec: algorithms.md §12.2 item 4; logs.md §7.2 items 4–8).

Order as in GADGET-2: [PM step: long-range force] -> tree gravity (the tree driver repeats the
walk at Ti_Current == 0 with the relative criterion) -> [FORCETEST direct sums] -> [gas:
density, hmax update, hydro force].  The long-range PM force and SPH are later issues; a run
that needs them stops at start-up with a clear message (see `init.refuse_unimplemented`).
"""

from .endrun import EndRun
from .logs import print_root



def compute_accelerations(run) -> None:
    from . import gravtree

    print_root(run, "Start force computation...\n")
    if run.cfg.PMGRID and run.state.pm_ti_endstep == run.state.ti_current:
        raise EndRun(1, "pygadget2: the PM long-range force (PMGRID) is not implemented yet.\n")
    gravtree.gravity_tree(run)  # repeats the walk at Ti_Current == 0 with criterion 1; times CPU_Gravity
    if run.cfg.FORCETEST:
        from . import gravtree_forcetest

        gravtree_forcetest.gravity_forcetest(run)
    if run.state.tot_n_gas > 0:
        raise EndRun(1, "pygadget2: SPH (density and hydro forces) is not implemented yet.\n")
    print_root(run, "force computation done.\n")

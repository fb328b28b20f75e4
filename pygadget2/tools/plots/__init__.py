"""Pictures of a run (PNG via matplotlib, the optional extra ``pip install 'pygadget2[plots]'``),
the counterpart of GADGET-2's IDL scripts in `Analysis/` (energy_galaxy.pro, show_galaxy.pro,
show_gas.pro):

* ``pygadget2-plot-energy`` (:func:`plot_energy`): energy.txt components against time and the
  relative error of the total (spec logs.md §2);
* ``pygadget2-plot-map`` (:func:`plot_density_maps`): projected density by particle type;
* ``pygadget2-plot-profile`` (:func:`plot_profiles`): radial density, circular velocity and gas
  temperature;
* ``pygadget2-plot-power`` (:func:`plot_power`): the power spectrum of a periodic snapshot;
* ``pygadget2-plot-compare`` (:func:`compare_runs`): one run against a reference run (energy
  curves and per-field snapshot differences).

Every function returns the matplotlib Figure (its artists hold the plotted data) and writes
the PNG when given a file name.
"""

from .compare_runs import compare_runs
from .energy import plot_energy, read_energy
from .maps import plot_density_maps
from .power import plot_power
from .profiles import plot_profiles

__all__ = ["compare_runs", "plot_energy", "read_energy", "plot_density_maps", "plot_power", "plot_profiles"]

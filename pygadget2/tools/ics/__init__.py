"""Initial-condition generators for GADGET-2 / pygadget2, each a console script with ``--help``,
seeded and deterministic, writing SnapFormat 1, 2 or 3 with :mod:`pygadget2.snapformat`:

* ``pygadget2-ic-gassphere`` (:mod:`.gassphere`): Evrard's cold gas sphere (GADGET-2's
  ``gassphere`` example);
* ``pygadget2-ic-disk`` (:mod:`.diskgalaxy`): an isolated disk galaxy as MakeDiskGalaxy makes
  them (Hernquist halo, exponential disk, optional bulge and gas disk);
* ``pygadget2-ic-combine`` (:mod:`.combine`): two galaxies on a parabolic or elliptic orbit, as
  CombineGalaxies does;
* ``pygadget2-ic-cosmo`` (:mod:`.cosmobox`): a periodic box from a power spectrum by the
  Zel'dovich approximation, as N-GenIC does (spectra in :mod:`.spectrum`);
* ``pygadget2-powerspec`` (:mod:`.powerspec`): the power spectrum of any periodic snapshot.

Default units are GADGET-2's usual internal ones (length kpc/h, mass 1e10 Msun/h, velocity
km/s; spec parameters.md, the reference parameter files); every tool takes the three
``--unit-*`` options named like the parameter-file tags.  Shared helpers: :mod:`.common`.
"""

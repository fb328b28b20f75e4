"""A GADGET-2 parameter file for a collisionless, non-comoving run of generated ICs: all 65 tags
GADGET-2.0.7 requires (pygadget2.parameters.TAGS, begrun.c read_parameter_file), with the
values of the bundled example (parameterfiles/collision.param) unless overridden.  Used by the
tests that run the generators' ICs and handy for a first run of one's own ICs:

    from pygadget2.tools.ics.paramfile import write_parameter_file
    write_parameter_file("run.param", InitCondFile="ICs/disk.dat", OutputDir="out/", TimeMax=0.1,
                         SofteningHalo=0.8, SofteningDisk=0.2)
"""

from ...parameters import TAGS

DEFAULTS = {
    "InitCondFile": "ICs/ics.dat", "OutputDir": "output/", "SnapshotFileBase": "snapshot",
    "EnergyFile": "energy.txt", "CpuFile": "cpu.txt", "InfoFile": "info.txt", "TimingsFile": "timings.txt",
    "RestartFile": "restart", "ResubmitCommand": "none", "OutputListFilename": "outputs.txt", "OutputListOn": 0,
    "Omega0": 0, "OmegaBaryon": 0, "OmegaLambda": 0, "HubbleParam": 1.0, "BoxSize": 0,
    "PeriodicBoundariesOn": 0, "TimeOfFirstSnapshot": 0, "CpuTimeBetRestartFile": 36000.0,
    "TimeBetStatistics": 0.01, "TimeBegin": 0.0, "TimeMax": 0.1, "TimeBetSnapshot": 0.05,
    "UnitVelocity_in_cm_per_s": 1e5, "UnitLength_in_cm": 3.085678e21, "UnitMass_in_g": 1.989e43,
    "TreeDomainUpdateFrequency": 0.1, "ErrTolIntAccuracy": 0.025, "ErrTolTheta": 0.5, "ErrTolForceAcc": 0.005,
    "MinGasHsmlFractional": 0.25, "MaxSizeTimestep": 0.005, "MinSizeTimestep": 0.0, "MaxRMSDisplacementFac": 0.2,
    "ArtBulkViscConst": 0.8, "CourantFac": 0.15, "DesNumNgb": 50, "MaxNumNgbDeviation": 2,
    "ComovingIntegrationOn": 0, "ICFormat": 1, "SnapFormat": 1, "NumFilesPerSnapshot": 1,
    "NumFilesWrittenInParallel": 1, "ResubmitOn": 0, "TypeOfTimestepCriterion": 0, "TypeOfOpeningCriterion": 1,
    "TimeLimitCPU": 36000, "BufferSize": 25, "PartAllocFactor": 1.5, "TreeAllocFactor": 0.8,
    "GravityConstantInternal": 0, "InitGasTemp": 0, "MinGasTemp": 0,
}
for _tag, _kind in TAGS:
    if _tag.startswith("Softening"):
        DEFAULTS.setdefault(_tag, 0)


def parameter_text(**overrides):
    """The parameter file's text; every override must be one of the 65 tags."""
    unknown = sorted(set(overrides) - {tag for tag, _ in TAGS})
    if unknown:
        raise ValueError("not GADGET-2 parameter tags: %s" % ", ".join(unknown))
    values = dict(DEFAULTS, **overrides)
    for soft in ("Halo", "Disk", "Bulge", "Gas", "Stars", "Bndry"):
        if "Softening%sMaxPhys" % soft not in overrides:
            values["Softening%sMaxPhys" % soft] = values["Softening%s" % soft]
    return "".join("%-26s %s\n" % (tag, values[tag]) for tag, _ in TAGS)


def write_parameter_file(path, **overrides):
    with open(path, "w") as fh:
        fh.write(parameter_text(**overrides))
    return path

"""Sizes of GADGET-2's C structs under an option set (spec: formats.md §7, logs.md §7.1 item 5;
GADGET-2 file: `allvars.h`).

GADGET-2 prints some `sizeof(struct ...)` values on stdout (the communication-buffer capacities
of `allocate_commbuffers()`, the "Allocated ... MByte for particle storage. 68" lines), and the
sizes decide the restart-file layout.  They depend on the compile-time options, so they are
computed here from a description of each struct's members under x86-64 natural alignment: every
member is aligned to its own size, a struct or union to its largest member, and the total is
padded to that alignment.

``sizeof(name, cfg)`` takes a complete option set (the generated config module, or the same
attributes in a namespace: `cfg.DOUBLEPRECISION`, `cfg.PMGRID`, ...).
"""

# C scalar types: (size, alignment).  "FLOAT" is GADGET's FLOAT: float, double with
# DOUBLEPRECISION.
_SCALARS = {"int": 4, "uint": 4, "float": 4, "double": 8, "u64": 8}


def _on(cfg, name) -> bool:
    return bool(getattr(cfg, name))


def _float(cfg) -> str:
    return "double" if _on(cfg, "DOUBLEPRECISION") else "float"


def _particle_data(cfg):
    f = _float(cfg)
    members = [(f, 3), (f, 1), (f, 3), (f, 3)]  # Pos, Mass, Vel, GravAccel
    if _on(cfg, "PMGRID"):
        members.append((f, 3))  # GravPM
    if _on(cfg, "FORCETEST"):
        members.append((f, 3))  # GravAccelDirect
    members += [(f, 1), (f, 1)]  # Potential, OldAcc
    members.append(("u64" if _on(cfg, "LONGIDS") else "uint", 1))  # ID
    members += [("int", 3)]  # Type, Ti_endstep, Ti_begstep
    if _on(cfg, "FLEXSTEPS"):
        members.append(("int", 1))  # FlexStepGrp
    members.append(("float", 1))  # GravCost
    if _on(cfg, "PSEUDOSYMMETRIC"):
        members.append(("float", 1))  # AphysOld
    return ("struct", members)


def _sph_particle_data(cfg):
    # Entropy Density Hsml Left Right NumNgb Pressure DtEntropy HydroAccel[3] VelPred[3]
    # DivVel CurlVel Rot[3] DhsmlDensityFactor MaxSignalVel: 21 FLOATs
    return ("struct", [(_float(cfg), 21)])


def _node(cfg):
    f = _float(cfg)
    members = [(f, 1), (f, 3)]  # len, center
    if _on(cfg, "ADAPTIVE_GRAVSOFT_FORGAS"):
        members.append((f, 1))  # maxsoft
    walk = ("struct", [(f, 3), (f, 1), ("int", 4)])  # s, mass, bitflags sibling nextnode father
    members.append(("union", [("int", 8), walk]))  # suns[8] | d
    return ("struct", members)


def _ext_node(cfg):
    return ("struct", [(_float(cfg), 4)])  # hmax, vs[3]


def _domain_node(cfg):
    f = _float(cfg)
    members = [(f, 3), (f, 3), (f, 1)]  # s, vs, mass
    if _on(cfg, "UNEQUALSOFTENINGS"):
        members.append((f if _on(cfg, "ADAPTIVE_GRAVSOFT_FORGAS") else "int", 1))
    return ("struct", members)


def _gravdata_in(cfg):
    f = _float(cfg)
    members = [("union", [(f, 3), (f, 3), (f, 1)])]  # Pos | Acc | Potential
    if _on(cfg, "UNEQUALSOFTENINGS"):
        members.append(("int", 1))  # Type
        if _on(cfg, "ADAPTIVE_GRAVSOFT_FORGAS"):
            members.append((f, 1))  # Soft
    members.append(("union", [(f, 1), ("int", 1)]))  # OldAcc | Ninteractions
    return ("struct", members)


def _gravdata_index(cfg):
    return ("struct", [("int", 3)])  # Task, Index, SortIndex


def _densdata_in(cfg):
    return ("struct", [(_float(cfg), 7), ("int", 2)])  # Pos Vel Hsml; Index Task


def _densdata_out(cfg):
    return ("struct", [(_float(cfg), 7)])  # Rho Div Rot[3] DhsmlDensity Ngb


def _hydrodata_in(cfg):
    # Pos Vel Hsml Mass Density Pressure F1 DhsmlDensityFactor; Timestep Task Index
    return ("struct", [(_float(cfg), 12), ("int", 3)])


def _hydrodata_out(cfg):
    return ("struct", [(_float(cfg), 5)])  # Acc[3] DtEntropy MaxSignalVel


STRUCTS = {
    "particle_data": _particle_data,
    "sph_particle_data": _sph_particle_data,
    "NODE": _node,
    "extNODE": _ext_node,
    "DomainNODE": _domain_node,
    "gravdata_in": _gravdata_in,
    "gravdata_index": _gravdata_index,
    "densdata_in": _densdata_in,
    "densdata_out": _densdata_out,
    "hydrodata_in": _hydrodata_in,
    "hydrodata_out": _hydrodata_out,
}


def _layout(member):
    """(size, alignment) of a member: (scalar, count), ("struct", [...]) or ("union", [...])."""
    kind, body = member
    if kind in _SCALARS:
        return _SCALARS[kind] * body, _SCALARS[kind]
    parts = [_layout(m) for m in body]
    align = max(a for _, a in parts)
    if kind == "union":
        size = max(s for s, _ in parts)
    else:
        size = 0
        for part_size, part_align in parts:
            size = -(-size // part_align) * part_align + part_size
    return -(-size // align) * align, align


def sizeof(name: str, cfg) -> int:
    """`sizeof(struct name)` of GADGET-2 compiled with the options of `cfg` (x86-64)."""
    try:
        builder = STRUCTS[name]
    except KeyError:
        raise KeyError("unknown GADGET-2 struct %r (known: %s)" % (name, ", ".join(STRUCTS)))
    return _layout(builder(cfg))[0]

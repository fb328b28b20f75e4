"""The picture tools (pygadget2/tools/plots/): each writes a PNG whose pixels are checked, and the
plotted data are read back from the figure's artists and compared with the input."""

import os

import numpy as np
import pytest

pytest.importorskip("matplotlib")
import matplotlib.image as mpimg  # noqa: E402

from pygadget2.tools.ics import common, cosmobox, gassphere  # noqa: E402
from pygadget2.tools.ics import profiles as prof  # noqa: E402
from pygadget2.tools import plots  # noqa: E402
from pygadget2.tools.plots import energy as energy_tool  # noqa: E402

RUN = os.path.join("reference", "runs", "galaxy_fmt1", "output")


def check_png(path, min_size=(300, 300)):
    image = mpimg.imread(path)
    assert image.shape[1] >= min_size[0] and image.shape[0] >= min_size[1]
    rgb = image[..., :3]
    non_white = np.mean(np.any(rgb < 0.95, axis=2))
    assert 0.02 < non_white < 0.95  # something drawn, not a blank or solid page
    return image


def test_energy_plot(tmp_path, shared_dir):
    path = os.path.join(shared_dir, RUN, "energy.txt")
    png = tmp_path / "energy.png"
    assert energy_tool.main([path, "-o", str(png), "--by-type"]) == 0
    image = check_png(png)
    assert image.shape[:2] == (700, 800)
    fig = plots.plot_energy(path)
    data = np.loadtxt(path)
    top, bottom = fig.axes
    lines = {line.get_label(): line for line in top.lines}
    assert np.array_equal(lines["kinetic"].get_ydata(), data[:, 3])
    assert np.array_equal(lines["total"].get_ydata(), data[:, 1] + data[:, 2] + data[:, 3])
    err = bottom.lines[0].get_ydata()
    total = data[:, 1] + data[:, 2] + data[:, 3]
    assert np.allclose(err, (total - total[0]) / abs(total[0])) and err[0] == 0


def test_density_maps(tmp_path):
    galaxy = [common.equal_mass_component(1, common.isotropic(prof.hernquist_radii(4000, 5.0, np.random.default_rng(1)),
                                                              np.random.default_rng(2)), np.zeros((4000, 3)), 10.0),
              common.equal_mass_component(2, np.random.default_rng(3).normal(0, [3, 3, 0.3], (2000, 3)),
                                          np.zeros((2000, 3)), 2.0)]
    common.write_ics(tmp_path / "g.dat", galaxy)
    png = tmp_path / "map.png"
    fig = plots.plot_density_maps(tmp_path / "g.dat", png, extent=20.0, bins=100, centre="origin")
    check_png(png)
    assert len(fig.axes) == 2 * 3 + 6  # six maps and their colour bars
    disk_xy, disk_xz = fig.axes[3], fig.axes[4]  # the colour bars come after the six maps
    for ax, comp in ((fig.axes[0], galaxy[0]), (disk_xy, galaxy[1])):
        image = np.ma.filled(ax.images[0].get_array(), np.nan)
        pixel_area = (40.0 / 100) ** 2
        inside = np.all(np.abs(comp.pos[:, :2]) < 20.0, axis=1)
        assert np.nansum(10.0 ** image) * pixel_area == pytest.approx(comp.mass[inside].sum(), rel=1e-6)
    xy = np.ma.filled(disk_xy.images[0].get_array(), np.nan)
    xz = np.ma.filled(disk_xz.images[0].get_array(), np.nan)
    assert np.sum(np.isfinite(xz)) < 0.5 * np.sum(np.isfinite(xy))  # thin disk: flat edge-on


def test_profiles_plot_density_vc_temperature(tmp_path):
    rng = np.random.default_rng(4)
    r = prof.hernquist_radii(20000, 2.0, rng, r_max=200.0)
    halo = common.equal_mass_component(1, common.isotropic(r, rng), np.zeros((20000, 3)), 5.0)
    gas = gassphere.evrard_sphere(3000, mass=1.0, radius=10.0, sampling="random", seed=5)
    gas.u = np.full(gas.n, common.u_from_temperature(2e5)[()])
    common.write_ics(tmp_path / "h.dat", [gas, halo])
    png = tmp_path / "profile.png"
    fig = plots.plot_profiles(tmp_path / "h.dat", png, centre="origin", rmin=0.5, rmax=50.0, nbins=20)
    check_png(png)
    dens, vc, temp = fig.axes
    by_label = {line.get_label(): line for line in dens.lines}
    x, y = by_label["halo"].get_xdata(), by_label["halo"].get_ydata()
    top = prof.hernquist_mass(200.0, 1.0, 2.0)
    expect = prof.hernquist_density(x, 5.0, 2.0) / top
    assert np.median(np.abs(y / expect - 1)) < 0.1
    vc_all = {line.get_label(): line for line in vc.lines}["all"]
    edges = vc_all.get_xdata()
    expect_vc = np.sqrt(common.Units().G * (prof.hernquist_mass(edges, 5.0, 2.0) / top
                                            + np.minimum(edges / 10.0, 1.0) ** 2) / edges)
    assert np.allclose(vc_all.get_ydata(), expect_vc, rtol=0.05)
    t = temp.lines[0].get_ydata()
    assert np.allclose(t[np.isfinite(t)], 2e5, rtol=1e-5)


def test_power_plot_reads_back_the_measurement(tmp_path):
    box = cosmobox.ZeldovichBox(n=16, seed=2)
    common.write_ics(tmp_path / "box.dat", box.components(), header=box.header())
    png = tmp_path / "power.png"
    fig = plots.plot_power(tmp_path / "box.dat", png, ngrid=32, linear=True)
    check_png(png)
    from pygadget2.tools.ics import powerspec
    ps, _ = powerspec.snapshot_power(tmp_path / "box.dat", ngrid=32)
    measured = fig.axes[0].lines[0]
    assert np.allclose(measured.get_xdata(), ps.k * 1000) and np.allclose(measured.get_ydata(), ps.power * 1e-9)
    ratio = fig.axes[1].lines[0].get_ydata()
    assert np.allclose(ratio, ps.power / box.input_power(ps.k), rtol=1e-6)
    assert np.median(np.abs(ratio[:4] - 1)) < 0.3


def test_compare_runs(tmp_path, shared_dir):
    a = os.path.join(shared_dir, "reference", "runs", "galaxy_fmt1", "output")
    b = os.path.join(shared_dir, "reference", "runs", "galaxy_fmt2", "output")
    png = tmp_path / "compare.png"
    fig = plots.compare_runs(a, b, png)
    check_png(png)
    ax_e, ax_de, ax_s = fig.axes
    assert np.all(ax_de.lines[0].get_ydata() == 0)  # GADGET-2's format 1 and 2 runs: same energies
    labels = [line.get_label() for line in ax_s.lines]
    assert "POS median" in labels and "VEL max" in labels
    for line in ax_s.lines:  # identical snapshots: every difference drawn at the floor
        assert np.all(line.get_ydata() == plots.compare_runs.__globals__["FLOOR"])
    times = ax_s.lines[0].get_xdata()
    assert len(times) == len([f for f in os.listdir(a) if f.startswith("snapshot_")])


def test_compare_runs_shows_a_difference(tmp_path):
    for name, shift in (("a", 0.0), ("b", 0.01)):
        d = tmp_path / name
        d.mkdir()
        rng = np.random.default_rng(1)
        pos = rng.normal(size=(100, 3)) + 5
        common.write_ics(d / "snapshot_000", [common.equal_mass_component(1, pos * (1 + shift), pos, 1.0)])
        (d / "energy.txt").write_text(" ".join(["0"] * 3 + ["%g" % (1 + shift)] + ["0"] * 24) + "\n")
    fig = plots.compare_runs(str(tmp_path / "b"), str(tmp_path / "a"))
    ax_e, ax_de, ax_s = fig.axes
    assert ax_de.lines[0].get_ydata()[0] == pytest.approx(0.01)
    pos_median = [line for line in ax_s.lines if line.get_label() == "POS median"][0]
    assert pos_median.get_ydata()[0] == pytest.approx(0.01, rel=1e-3)


def test_compare_command_draws_the_runs_with_plot(tmp_path, shared_dir, capsys):
    from pygadget2.tools import compare as compare_tool

    a = os.path.join(shared_dir, "reference", "runs", "galaxy_np1", "output")
    b = os.path.join(shared_dir, "reference", "runs", "galaxy_np2", "output")
    png = tmp_path / "runs.png"
    status = compare_tool.main([a, b, "--plot", str(png)])
    assert status == 1  # different runs: the numeric report still decides the exit status
    assert "picture: %s" % png in capsys.readouterr().out
    image = check_png(png)
    assert image.shape[0] > image.shape[1]  # the three stacked panels of plots.compare_runs
    with pytest.raises(SystemExit):
        compare_tool.main([os.path.join(a, "snapshot_000"), os.path.join(b, "snapshot_000"), "--plot", str(png)])


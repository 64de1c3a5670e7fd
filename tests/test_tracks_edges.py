"""Edges of the tracked-tissue module (mutation-testing survivors), against hand computations.

- validation of orientation must not depend on the unit of length: a counter-clockwise cell of
  projected area below 1 (here ~0.017 on a unit sphere) is accepted, its clockwise mirror is not;
- the reference check of :func:`goodness_of_fit` (Ā, P̄ against the README's values) runs by
  default exactly for ``source == "killifish"`` and otherwise as ``check_reference`` says;
- the loader's frame-1 cross-check names the cell whose area or perimeter differs between
  ``APinicial_m_3.txt`` and ``0_dat_exp_cel.txt`` (a copy of the data with one value changed).
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.errors import TissueError
from vertexpulse.paper import goodness_of_fit, load_killifish, validate_tracks


def _hexagon(radius=1.0, ring=0.2, n_frames=2):
    """Centre vertex 0 and ring vertices 1..6 on a sphere of ``radius`` (angle increasing =
    counter-clockwise seen from +z, i.e. from outside), six triangular cells."""
    ang = np.arange(6) * np.pi / 3
    xy = np.vstack([[0.0, 0.0], ring * np.column_stack([np.cos(ang), np.sin(ang)])])
    frames = []
    for f in range(n_frames):
        q = xy * (1 + 0.05 * f)
        frames.append(np.column_stack([q, np.sqrt(radius**2 - (q**2).sum(axis=1))]))
    cells = [np.array([0, 1 + k, 1 + (k + 1) % 6]) for k in range(6)]
    return 0.2 * np.arange(n_frames), np.stack(frames), cells


def _triangle_area(p):
    return 0.5 * np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))


def test_small_counter_clockwise_cells_are_accepted():
    """Cells of area ~0.017 (unit sphere, ring of radius 0.2; hand value from the cross
    product, < 1) are counter-clockwise and pass; the same cells listed clockwise fail."""
    times, pos, cells = _hexagon()
    areas = [_triangle_area(pos[0, c]) for c in cells]
    assert max(areas) < 0.05
    tr = validate_tracks(times, pos, cells, np.arange(1, 7))
    assert tr.n_cells == 6 and tr.radius == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(TissueError, match="cell 0 is not counter-clockwise"):
        validate_tracks(times, pos, [c[::-1] for c in cells], np.arange(1, 7))


def _measured(source):
    times, pos, cells = _hexagon(radius=100.0, ring=20.0, n_frames=3)
    areas = np.array([[_triangle_area(frame[c]) for c in cells] for frame in pos])
    perims = np.array([[sum(np.linalg.norm(frame[c[k]] - frame[c[k - 1]]) for k in range(3))
                        for c in cells] for frame in pos])
    tr = validate_tracks(times, pos, cells, np.arange(1, 7), border_cells=[0, 1], areas=areas,
                         perimeters=perims, source=source)
    return tr, areas, perims


def test_goodness_of_fit_checks_the_reference_by_default_only_for_killifish():
    """With ``source = "killifish"`` the default (None) checks Ā, P̄ against the README's
    7658.7728 / 334.5 and fails for this small tissue; False skips the check, and the result is
    then the hand value of E1, E2 (one changed area and perimeter). With another source the
    default does not check and True does."""
    tr, areas, perims = _measured("killifish")
    sim_a, sim_p = areas.copy(), perims.copy()
    sim_a[1, 2] += 3.0
    sim_p[2, 3] -= 1.5
    with pytest.raises(ValueError, match="differ from the README"):
        goodness_of_fit(sim_a, sim_p, tr, frames=range(1, 4))
    e1, e2 = goodness_of_fit(sim_a, sim_p, tr, frames=range(1, 4), check_reference=False)
    a_bar, p_bar = areas[0].mean(), perims[0].mean()
    assert e1 == pytest.approx(9.0 / (3 * 4 * a_bar**2), rel=1e-12)
    assert e2 == pytest.approx(2.25 / (3 * 4 * p_bar**2), rel=1e-12)

    other, _, _ = _measured("my lab")
    assert goodness_of_fit(sim_a, sim_p, other, frames=range(1, 4)) == pytest.approx((e1, e2))
    with pytest.raises(ValueError, match="differ from the README"):
        goodness_of_fit(sim_a, sim_p, other, frames=range(1, 4), check_reference=True)


@pytest.mark.data
@pytest.mark.parametrize("d_area, d_perim", [(0.0, 1.0), (1.0, 0.0), (2.0, 1.0)],
                         ids=["perimeter", "area", "both"])
def test_killifish_frame1_mismatch_names_the_cell(killifish_data, tmp_path, d_area, d_perim):
    """A copy of the data whose ``APinicial_m_3.txt`` differs from ``0_dat_exp_cel.txt`` for
    cell 7 only (in the perimeter, the area or both) is rejected naming cell 7."""
    for p in killifish_data.iterdir():
        if p.name != "APinicial_m_3.txt":
            (tmp_path / p.name).symlink_to(p)
    lines = (killifish_data / "APinicial_m_3.txt").read_text().splitlines()
    out = []
    for line in lines:
        parts = line.split()
        if parts and int(float(parts[0])) == 7:
            line = f"{parts[0]} {float(parts[1]) + d_area:.6f} {float(parts[2]) + d_perim:.6f}"
        out.append(line)
    (tmp_path / "APinicial_m_3.txt").write_text("\n".join(out) + "\n")
    with pytest.raises(TissueError, match=r"APinicial_m_3\.txt: cell 7: frame-1 area/perimeter"):
        load_killifish(tmp_path)


def _linked_copy(src, dst, skip=()):
    for p in src.iterdir():
        if p.name not in skip:
            (dst / p.name).symlink_to(p)


@pytest.mark.data
def test_killifish_loader_sphere_tolerance_is_relative_to_the_radius(killifish_data, tmp_path):
    """A frame-1 vertex moved radially by 5e-4 R (inside the 1e-3 relative tolerance) loads;
    moved by 2e-3 R it is rejected naming the file line, the vertex and the cell."""
    lines = (killifish_data / "pos_time_sindrift_esfera.txt").read_text().splitlines()

    def write(folder, factor):
        out = []
        for line in lines:
            p = line.split()
            if p and p[0] == "10" and p[1] == "1":
                xyz = [float(v) * factor for v in p[2:]]
                line = f"{p[0]} {p[1]} " + " ".join(f"{v:.6f}" for v in xyz)
            out.append(line)
        folder.mkdir()
        _linked_copy(killifish_data, folder, skip=("pos_time_sindrift_esfera.txt",))
        (folder / "pos_time_sindrift_esfera.txt").write_text("\n".join(out) + "\n")
        return folder

    load_killifish(write(tmp_path / "inside", 1 + 5e-4))
    with pytest.raises(TissueError, match=r"pos_time_sindrift_esfera\.txt line \d+: vertex 10 "
                                          r"\(cell \d+, .*is not on the sphere at frame 1"):
        load_killifish(write(tmp_path / "outside", 1 + 2e-3))


@pytest.mark.data
def test_killifish_loader_measurement_files(killifish_data, tmp_path):
    """A measurement file missing just before the last one is named; files up to the last
    tracked frame load; one beyond the tracks is refused."""
    exp = killifish_data / "datos_exp_celulas"
    ks = sorted(int(p.name.split("_")[0]) for p in exp.glob("*_dat_exp_cel.txt"))
    n_frames = load_killifish(killifish_data).n_frames

    def copy(name, extra=(), drop=()):
        d = tmp_path / name
        d.mkdir()
        _linked_copy(killifish_data, d, skip=("datos_exp_celulas",))
        (d / "datos_exp_celulas").mkdir()
        for k in ks:
            if k not in drop:
                (d / "datos_exp_celulas" / f"{k}_dat_exp_cel.txt").symlink_to(
                    exp / f"{k}_dat_exp_cel.txt")
        for k in extra:
            (d / "datos_exp_celulas" / f"{k}_dat_exp_cel.txt").symlink_to(
                exp / f"{ks[-1]}_dat_exp_cel.txt")
        return d

    with pytest.raises(TissueError, match=rf"{ks[-2]}_dat_exp_cel\.txt: missing file"):
        load_killifish(copy("gap", drop=(ks[-2],)))
    full = load_killifish(copy("full", extra=range(ks[-1] + 1, n_frames)))
    assert np.isfinite(full.areas[n_frames - 1]).all()
    with pytest.raises(TissueError, match=rf"measurements up to frame {n_frames + 1} but the "
                                          rf"tracks have {n_frames} frames"):
        load_killifish(copy("beyond", extra=range(ks[-1] + 1, n_frames + 1)))


def test_a_written_pulse_table_reads_back(tmp_path):
    from vertexpulse.paper import PULSE_DTYPE, read_pulse_table, write_pulse_table

    table = np.zeros(2, dtype=PULSE_DTYPE)
    table[0] = (3, 0.25, 1.6, True, 0.4123456789, 0.5)
    table[1] = (7, 2.0, 3.0, False, 1.25, 0.3)
    path = write_pulse_table(table, tmp_path / "p.txt", comment="two pulses\nby hand")
    text = path.read_text()
    assert text.startswith("# two pulses\n# by hand\n# cell t0")
    back = read_pulse_table(path, 10)
    np.testing.assert_array_equal(back["cell"], [3, 7])
    np.testing.assert_array_equal(back["on"], [True, False])
    np.testing.assert_allclose(back["amplitude"], [0.412346, 1.25], rtol=0, atol=1e-12)
    np.testing.assert_allclose(back["t0"], table["t0"])

"""The pore network of a periodic bed (jaxsd.network): inscribed circles and spheres, the
Delaunay network of cubic arrays (known holes and windows), locating, export, junction
passages, junction rules and the network filtration walk. NumPy only: no compilation."""

import dataclasses
import math

import numpy as np
import pytest

from jaxsd import network as nw
from jaxsd import scenes


def _max_min_on_grid(c, a, m=400):
    """Brute force: max over a barycentric grid of the triangle of min_i(|p - c_i| - a_i)."""
    i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
    keep = i + j <= m
    u, v = i[keep] / m, j[keep] / m
    p = c[0] + u[:, None] * (c[1] - c[0]) + v[:, None] * (c[2] - c[0])
    f = np.min(np.linalg.norm(p[:, None] - c[None], axis=-1) - a, axis=1)
    return f.max()


def test_throat_radius_of_known_triangles():
    a = 1.0
    s = 3.0  # equilateral: the centre is the circumcentre, s / sqrt(3) from each vertex
    tri = np.array([[0, 0, 0], [s, 0, 0], [s / 2, s * math.sqrt(3) / 2, 0]])
    r, centre = nw.throat_radius(tri, a)
    assert r == pytest.approx(s / math.sqrt(3) - a, abs=1e-13)
    np.testing.assert_allclose(centre, tri.mean(0), atol=1e-13)
    # right isosceles (half a square face): the hypotenuse's midpoint, on the boundary
    tri = np.array([[0, 0, 0], [s, 0, 0], [0, s, 0]])
    r, centre = nw.throat_radius(tri, a)
    assert r == pytest.approx(s / math.sqrt(2) - a, abs=1e-13)
    np.testing.assert_allclose(centre, [s / 2, s / 2, 0], atol=1e-13)


def test_throat_radius_against_brute_force_any_radii():
    rng = np.random.default_rng(3)
    for _ in range(12):
        c = rng.uniform(-3, 3, (3, 3))
        a = rng.uniform(0.2, 1.2, 3)
        r, centre = nw.throat_radius(c, a)
        brute = _max_min_on_grid(c, a)
        # the exact maximum is at least the grid's, and the grid is within one grid
        # step of it (f is 1-Lipschitz)
        step = np.max(np.linalg.norm(c - np.roll(c, 1, 0), axis=1)) / 400
        assert brute - 1e-12 <= r <= brute + step
        # the point it names gives that value, and lies in the triangle's plane
        assert np.min(np.linalg.norm(centre - c, axis=1) - a) == pytest.approx(r, abs=1e-12)
        normal = np.cross(c[1] - c[0], c[2] - c[0])
        assert abs(normal @ (centre - c[0])) < 1e-10 * np.linalg.norm(normal)


def test_throat_radius_vectorises():
    rng = np.random.default_rng(4)
    c, a = rng.uniform(-3, 3, (5, 3, 3)), rng.uniform(0.2, 1.2, (5, 3))
    r, _ = nw.throat_radius(c, a)
    assert r.shape == (5,)
    for k in range(5):
        assert r[k] == pytest.approx(nw.throat_radius(c[k], a[k])[0], abs=1e-14)


def test_inscribed_sphere_touches_all_four():
    c = 2.0 * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1.0]])  # regular
    r, centre, inside = nw.inscribed_sphere(c, 1.0)
    assert inside and r == pytest.approx(2 * math.sqrt(3) - 1, abs=1e-13)  # circumradius - a
    np.testing.assert_allclose(centre, 0.0, atol=1e-13)
    # a corner tetrahedron's circumcentre (2, 2, 2) lies outside it
    corner = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4.0]])
    r, centre, inside = nw.inscribed_sphere(corner, 1.0)
    assert not inside and r == pytest.approx(2 * math.sqrt(3) - 1, abs=1e-13)
    a = np.array([1.0, 0.7, 1.3, 0.5])
    r, centre, inside = nw.inscribed_sphere(c, a)
    assert inside
    np.testing.assert_allclose(np.linalg.norm(centre - c, axis=1) - a, r, atol=1e-12)


@pytest.fixture(scope="module")
def fcc():
    return nw.pore_network(scenes.cubic_array("fcc", 0.6, cells=1))


def test_fcc_holes_and_windows(fcc):
    """fcc: per cubic cell 8 tetrahedral holes and 4 octahedral ones, each octahedron cut
    into 4 tetrahedra around a diagonal (24 pores, 48 throats). Holes: s sqrt(6)/4 - a and
    s / sqrt(2) - a (s the nearest-neighbour distance); windows: the equilateral faces
    s / sqrt(3) - a (32) and the octahedra's inner right-isosceles faces s / sqrt(2) - a
    (16, their constriction at the octahedron's centre)."""
    s = fcc.box[0] / math.sqrt(2)
    assert (fcc.n_pores, fcc.n_throats) == (24, 48)
    tetra, octa = s * math.sqrt(6) / 4 - 1, s / math.sqrt(2) - 1
    assert np.sum(np.isclose(fcc.pore_radius, tetra, atol=1e-12)) == 8
    assert np.sum(np.isclose(fcc.pore_radius, octa, atol=1e-12)) == 16
    assert np.sum(np.isclose(fcc.throat_radius, s / math.sqrt(3) - 1, atol=1e-12)) == 32
    assert np.sum(np.isclose(fcc.throat_radius, octa, atol=1e-12)) == 16
    assert fcc.pore_volume.sum() == pytest.approx(np.prod(fcc.box), rel=1e-12)
    # at contact (s = 2) the holes are the textbook 0.225 a and 0.414 a
    touching = nw.pore_network(scenes.cubic_array("fcc", math.pi * math.sqrt(2) / 6 - 1e-9))
    assert np.unique(np.round(touching.pore_radius, 3)).tolist() == [0.225, 0.414]


def test_bcc_is_twelve_congruent_disphenoids():
    """bcc: the Delaunay cells are 12 tetragonal disphenoids per cubic cell (side c): hole
    c sqrt(5)/4 - a (0.291 a at contact), every face the window 3 sqrt(2) c / 8 - a."""
    net = nw.pore_network(scenes.cubic_array("bcc", 0.5))
    c = net.box[0]
    assert (net.n_pores, net.n_throats) == (12, 24)
    np.testing.assert_allclose(net.pore_radius, c * math.sqrt(5) / 4 - 1, atol=1e-12)
    np.testing.assert_allclose(net.throat_radius, 3 * math.sqrt(2) * c / 8 - 1, atol=1e-12)
    touching = nw.pore_network(scenes.cubic_array("bcc", math.sqrt(3) * math.pi / 8 - 1e-9))
    np.testing.assert_allclose(touching.pore_radius, (math.sqrt(5) - math.sqrt(3)) / math.sqrt(3),
                               atol=1e-7)  # fmt: skip


def test_simple_cubic_degenerate_but_consistent():
    """sc (spacing L, 2^3 cells): the 8 corners of a cube are co-spherical, so the split of
    each cube is arbitrary (jitter); every face is still one of the three triangles of
    cube corners: (L, L, L sqrt 2), (L, L sqrt 2, L sqrt 3), (L sqrt 2)^3, whose windows are
    L / sqrt(2) - a, L sqrt(3) / 2 - a, L sqrt(2/3) - a; the pores tile the box."""
    net = nw.pore_network(scenes.cubic_array("sc", 0.3, cells=2))
    spacing = net.box[0] / 2
    known = spacing * np.array([1 / math.sqrt(2), math.sqrt(3) / 2, math.sqrt(2 / 3)]) - 1
    assert np.all(np.min(np.abs(net.throat_radius[:, None] - known), axis=1) < 1e-12)
    assert net.pore_volume.sum() == pytest.approx(np.prod(net.box), rel=1e-12)
    assert net.n_throats == 2 * net.n_pores
    # the flat slivers' faces are oriented too: a uniform flow conserves volume in every
    # pore and carries the superficial velocity through the cell
    uniform = _uniform_flux(net)
    np.testing.assert_allclose(nw.flux_imbalance(uniform)[net.pore_volume > 0], 0, atol=1e-12)
    balance = np.sum(net.pore_face_sign * uniform.throat_flux[net.pore_throats], axis=1)
    np.testing.assert_allclose(balance, 0.0, atol=1e-12)
    assert nw.superficial_flux(uniform) == pytest.approx(1.0, abs=1e-12)
    # each pore's four faces are four distinct throat sides
    sides = {(int(t), int(s)) for t, s in zip(net.pore_throats.ravel(), net.pore_face_sign.ravel(),
                                               strict=True)}  # fmt: skip
    assert len(sides) == 4 * net.n_pores


@pytest.fixture(scope="module")
def packing():
    bed = scenes.random_packing(16, 0.5, seed=1)
    return bed, nw.pore_network(bed)


def test_random_packing_network_is_consistent(packing):
    bed, net = packing
    assert net.pore_volume.sum() == pytest.approx(np.prod(net.box), rel=1e-10)
    assert np.all(net.pore_volume > 0)
    # the two sides of each throat are the same triangle (up to the periodic shift)
    for t in range(net.n_throats):
        a, b = net.throat_conns[t]
        fa, fb = net.throat_face[t]
        va = net.pore_vertices()[a][[j for j in range(4) if j != fa]]
        vb = (
            net.pore_vertices()[b][[j for j in range(4) if j != fb]] + net.throat_shift[t] * net.box
        )
        assert sorted(map(tuple, np.round(va, 9))) == sorted(map(tuple, np.round(vb, 9)))
    # the normal points away from the first pore's opposite vertex
    opposite = net.pore_vertices()[net.throat_conns[:, 0], net.throat_face[:, 0]]
    assert np.all(np.sum((opposite - net.throat_vertices[:, 0]) * net.throat_normal, 1) < 0)


def test_polydisperse_packing_throats_against_brute_force():
    """A bed of two sizes: the network still tiles the cell, and a sample of its throat
    radii agrees with the brute-force maximum over each face (one grid step)."""
    radius = np.where(np.arange(16) % 2 == 0, 1.0, 0.6)
    net = nw.pore_network(scenes.random_packing(16, 0.4, seed=2, radius=radius))
    assert net.pore_volume.sum() == pytest.approx(np.prod(net.box), rel=1e-10)
    np.testing.assert_array_equal(net.bed_radius, radius)
    for t in range(0, net.n_throats, 25):
        c, a = net.throat_vertices[t], net.bed_radius[net.throat_spheres[t]]
        step = np.max(np.linalg.norm(c - np.roll(c, 1, 0), axis=1)) / 400
        assert _max_min_on_grid(c, a) - 1e-12 <= net.throat_radius[t]
        assert net.throat_radius[t] <= _max_min_on_grid(c, a) + step


def test_locate_finds_each_pore_in_any_image(packing):
    _, net = packing
    rng = np.random.default_rng(0)
    image = rng.integers(-3, 4, (net.n_pores, 3))
    np.testing.assert_array_equal(nw.locate(net, net.pore_coords + image * net.box),
                                  np.arange(net.n_pores))  # fmt: skip
    # points spread uniformly fall into pores in proportion to their volumes
    points = rng.uniform(0, 1, (40_000, 3)) * net.box
    counts = np.bincount(nw.locate(net, points), minlength=net.n_pores)
    expected = 40_000 * net.pore_volume / net.pore_volume.sum()
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected) + 1)


def test_export_round_trip(tmp_path, packing):
    _, net = packing
    net = dataclasses.replace(net, throat_flux=np.arange(net.n_throats, dtype=float))
    path = net.save(tmp_path / "network.npz")
    back = nw.load(path)
    for field in dataclasses.fields(nw.PoreNetwork):
        np.testing.assert_array_equal(getattr(back, field.name), getattr(net, field.name))
    d = net.to_openpnm()
    assert all(k.split(".")[0] in ("pore", "throat") for k in d)
    assert d["pore.coords"].shape == (net.n_pores, 3)
    assert d["throat.conns"].shape == (net.n_throats, 2)
    np.testing.assert_array_equal(d["throat.diameter"], 2 * net.throat_radius)
    np.testing.assert_array_equal(d["pore.diameter"], 2 * net.pore_radius)
    assert {"throat.flux", "throat.shift", "pore.volume"} <= set(d)
    try:
        import openpnm
    except ImportError:
        return
    pn = openpnm.network.Network()
    pn.update(d)
    assert pn.Np == net.n_pores and pn.Nt == net.n_throats


def _chain(net, length=4, across=1e-3):
    """A path through `length` neighbouring pores, as (times, corners, pores, throats):
    from each centroid to just before the face centroid (``across`` along the normal),
    straight through the face, then to the next centroid; each leg takes unit time, so
    the k-th face is crossed at t = 3k - 1.5."""
    pore, cell, points, pores, throats = 0, np.zeros(3), [net.pore_coords[0]], [0], []
    previous = -1
    for _ in range(length - 1):
        k = next(k for k in range(4) if net.pore_throats[pore, k] != previous)
        t = net.pore_throats[pore, k]
        sign = net.pore_face_sign[pore, k]
        face = net.throat_vertices[t].mean(0) - (sign < 0) * net.throat_shift[t] * net.box
        face = face + cell * net.box
        normal = sign * net.throat_normal[t]
        nxt = net.throat_conns[t, 1] if sign > 0 else net.throat_conns[t, 0]
        cell = cell + sign * net.throat_shift[t]
        points += [face - across * normal, face + across * normal,
                   net.pore_coords[nxt] + cell * net.box]  # fmt: skip
        pores.append(int(nxt)), throats.append(int(t))
        pore, previous = nxt, t
    return np.arange(len(points), dtype=float), np.array(points), pores, throats


def test_junction_passages_of_a_synthetic_path(packing):
    _, net = packing
    times, corners, pores, throats = _chain(net, 5)
    # sample the piecewise-linear path, never exactly on a face
    ts = np.linspace(0, times[-1], 301)
    path = np.stack([np.interp(ts, times, corners[:, i]) for i in range(3)], 1)
    got = nw.junction_passages(net, ts, path)
    assert got.pore.tolist() == pores
    assert got.exit[:-1].tolist() == throats and got.entry[1:].tolist() == throats
    assert got.entry[0] == -1 and got.exit[-1] == -1
    # the faces are crossed at t = 1.5, 4.5, ... (linear between the samples there: exact);
    # the waits are 3 (1.5 at the ends)
    np.testing.assert_allclose(got.t_out[:-1], times[2::3] - 0.5, atol=1e-12)
    np.testing.assert_allclose(got.waiting, [1.5, 3, 3, 3, 1.5], atol=1e-12)
    # faces and throats agree
    np.testing.assert_array_equal(net.pore_throats[got.pore[1:], got.entry_face[1:]], throats)


def test_coarse_samples_of_a_straight_path_are_refined(packing):
    _, net = packing
    ts = np.linspace(0.0, 1.0, 2001)
    start, velocity = np.array([0.3, 1.1, 2.2]), np.array([2.5, 0.4, -0.3]) * net.box[0]
    fine = nw.junction_passages(net, ts, start + ts[:, None] * velocity, depth=0)
    coarse = nw.junction_passages(net, ts[::100], start + ts[::100, None] * velocity)
    assert len(fine.pore) > 10 and np.all(fine.exit[:-1] >= 0)
    np.testing.assert_array_equal(coarse.pore, fine.pore)
    np.testing.assert_array_equal(coarse.exit, fine.exit)
    # a straight path at constant speed: every crossing time exact from any sampling
    np.testing.assert_allclose(coarse.t_out, fine.t_out, atol=1e-12)


def _uniform_flux(net, direction=(1.0, 0.0, 0.0)):
    """Flux of a uniform flow through each throat: divergence-free, so every tetrahedron's
    outflow balances its inflow exactly."""
    flux = net.throat_area * (net.throat_normal @ np.asarray(direction))
    return dataclasses.replace(net, throat_flux=flux)


def test_rules_from_a_uniform_flow(packing):
    net = _uniform_flux(packing[1])
    balance = np.sum(net.pore_face_sign * net.throat_flux[net.pore_throats], axis=1)
    np.testing.assert_allclose(balance, 0.0, atol=1e-12)
    flux = nw.flux_rule(net)
    np.testing.assert_allclose(flux.sum(1), 1.0, atol=1e-14)
    out = net.pore_face_sign * net.throat_flux[net.pore_throats]
    assert np.all(flux[out <= 0] == 0)
    largest = nw.largest_outflow_rule(net)
    assert np.all(largest.sum(1) == 1)
    np.testing.assert_array_equal(np.argmax(largest, 1), np.argmax(out, 1))


def test_superficial_flux_and_balancing(packing):
    """A uniform flow's throat fluxes carry exactly the superficial velocity through the
    cell's face (the throats crossing it form a surface spanning the cross-section); a
    perturbed flux is balanced back to zero divergence with the smallest correction, and a
    conserving flux is left as it is."""
    net = _uniform_flux(packing[1])
    assert nw.superficial_flux(net) == pytest.approx(1.0, abs=1e-12)
    assert nw.superficial_flux(net, axis=1) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(nw.balance_flux(net).throat_flux, net.throat_flux, atol=1e-12)
    noise = np.random.default_rng(2).normal(0, 0.1, net.n_throats) * net.throat_area
    noisy = dataclasses.replace(net, throat_flux=net.throat_flux + noise)
    assert nw.flux_imbalance(noisy).max() > 0.05
    fixed = nw.balance_flux(noisy)
    np.testing.assert_allclose(nw.flux_imbalance(fixed), 0.0, atol=1e-10)
    # the correction is the smallest in its norm: orthogonal (weighted) to every
    # divergence-free change, e.g. the uniform flows along y and z
    delta = (fixed.throat_flux - noisy.throat_flux) / net.throat_area
    for axis in (1, 2):
        assert abs(delta @ (net.throat_area * net.throat_normal[:, axis])) < 1e-10


def test_junction_table_counts_and_errors(packing):
    net = _uniform_flux(packing[1])
    times, corners, pores, throats = _chain(net, 3)
    ts = np.linspace(0, times[-1], 151)
    path = np.stack([np.interp(ts, times, corners[:, i]) for i in range(3)], 1)
    one = nw.junction_passages(net, ts, path)
    middle = one.pore[1]
    # the same passage 3 times, and one sphere held at another face of the middle pore
    other = next(k for k in range(4) if k not in (one.entry_face[1], one.exit_face[1]))
    table = nw.junction_table(net, [one] * 3, blocked=[(middle, one.entry_face[1], other)])
    assert table.pore.tolist() == [middle, middle]
    assert sorted(table.count.tolist()) == [1, 3] and table.n_entry.tolist() == [4, 4]
    row = int(np.argmax(table.count))
    assert table.p[row] == 0.75
    assert table.stderr[row] == pytest.approx(math.sqrt(0.75 * 0.25 / 4), abs=1e-15)
    assert table.blocked.tolist()[1 - row] == 1 and table.blocked[row] == 0
    assert table.exit[row] == throats[1] and table.exit_face[row] == one.exit_face[1]
    assert np.all(table.entry_face == one.entry_face[1])
    assert table.p_flux[row] == nw.flux_rule(net)[middle, one.exit_face[1]]
    rule = nw.measured_rule(net, table)
    assert rule[middle, one.entry_face[1], one.exit_face[1]] == 0.75
    assert rule[middle, one.entry_face[1], other] == 0.25
    np.testing.assert_allclose(rule.sum(2), 1.0, atol=1e-14)
    np.testing.assert_allclose(rule[:, 4], nw.flux_rule(net), atol=1e-15)


def test_filtration_exact_cases(packing):
    net = _uniform_flux(packing[1])
    rule = nw.flux_rule(net)
    # wider than every throat: each particle is captured at its first junction
    wide = nw.filtration(net, net.throat_radius.max() + 1e-9, rule, particles=500, cells=5)
    assert wide.captured.all() and wide.steps == 0
    assert np.all(wide.depth == 0.0) and wide.profile().tolist() == [1.0] * 5
    # a point particle passes everything; a straight uniform flow drives every walk on
    walk = nw.filtration(net, 0.0, rule, particles=500, cells=5)
    assert walk.passed.all() and not walk.captured.any() and not walk.stuck.any()
    assert walk.profile().tolist() == [0.0] * 5
    # the largest-outflow rule is deterministic: particles from one pore share one fate
    one = nw.filtration(net, np.median(net.throat_radius), nw.largest_outflow_rule(net),
                        particles=200, cells=3)  # fmt: skip
    assert set(np.unique(one.captured | one.passed | one.stuck)) == {True}


def test_first_junction_capture_matches_the_rule(packing):
    """The fraction captured at the first junction is sum_p w_p sum_k P_pk [r_k < a_p]
    (w: the inflow-weighted start), within four binomial standard errors."""
    net = _uniform_flux(packing[1])
    rule = nw.flux_rule(net)
    a_p = np.quantile(net.throat_radius, 0.3)
    inflow = np.maximum(-(net.pore_face_sign * net.throat_flux[net.pore_throats]), 0).sum(1)
    small = net.throat_radius[net.pore_throats] < a_p
    expected = np.sum(inflow / inflow.sum() * np.sum(rule * small, 1))
    run = nw.filtration(net, a_p, rule, particles=20_000, cells=1, max_steps=1)
    got = run.captured.mean()
    assert abs(got - expected) < 4 * math.sqrt(expected * (1 - expected) / 20_000)


def test_capture_profile_counts_by_cell():
    depth = np.array([0.2, 1.5, np.nan, 2.0, np.nan])
    np.testing.assert_allclose(nw.capture_profile(depth, 3), [0.2, 0.4, 0.6])


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="box"):
        nw.pore_network(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="shape"):
        nw.pore_network(np.zeros((4, 2)), box=(5, 5, 5))
    with pytest.raises(ValueError, match="2 cells or more"):
        nw.pore_network(scenes.cubic_array("sc", 0.3, cells=1))
    net = nw.pore_network(scenes.cubic_array("bcc", 0.5))
    with pytest.raises(ValueError, match="throat_flux"):
        nw.flux_rule(net)
    with pytest.raises(ValueError, match="rule"):
        nw.filtration(_uniform_flux(net), 0.1, np.ones((3, 4)))

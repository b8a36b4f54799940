"""The geometric streamline rule of jaxsd.network: tracer streamlines traced through a pore
to the throat they leave by (straight streamlines of a uniform flow, exact; a symmetric
junction of a bcc array in the bed's own Stokes flow, known by symmetry), the finite-size
rule built from them, and the comparison with a trajectory's exits."""

import dataclasses
import math

import numpy as np
import pytest

import jaxsd
from jaxsd import network as nw
from jaxsd import scenes

U = np.array([1.0, 0.3, -0.2])


def _uniform(p):
    return np.broadcast_to(U, np.shape(p))


def _with_uniform_flux(net, direction=U):
    flux = net.throat_area * (net.throat_normal @ np.asarray(direction))
    return dataclasses.replace(net, throat_flux=flux)


@pytest.fixture(scope="module")
def packing():
    bed = scenes.random_packing(16, 0.5, seed=1)
    return bed, nw.pore_network(bed)


@pytest.fixture(scope="module")
def sparse():
    """The centres of a random packing with spheres of radius 0.05: streamlines of a
    uniform flow seldom meet one."""
    bed = scenes.random_packing(16, 0.5, seed=1)
    return _with_uniform_flux(nw.pore_network(np.asarray(bed.fixed), 0.05, bed.box))


def _ray_exit(vertices, x0, u):
    """Where the ray x0 + t u leaves the tetrahedron: (face opposite vertex k, t), from the
    outward normals of the four face planes (independent of the barycentric test)."""
    best, t_best = -1, np.inf
    for k in range(4):
        face = vertices[[j for j in range(4) if j != k]]
        n = np.cross(face[1] - face[0], face[2] - face[0])
        if n @ (vertices[k] - face[0]) > 0:
            n = -n  # outward: away from the opposite vertex
        if n @ u > 0:
            t = n @ (face[0] - x0) / (n @ u)
            if t < t_best:
                best, t_best = k, t
    return best, t_best


def _ray_hits_a_sphere_by(net, x0, u, t_end, gap):
    """Whether x0 + t u comes within ``gap`` of a bed surface for some t in [0, t_end]
    (every image within reach)."""
    for c, a in zip(net.bed_centre, net.bed_radius, strict=True):
        for s in np.array(np.meshgrid(*[(-1, 0, 1)] * 3)).reshape(3, -1).T:
            d = x0 - (c + (np.floor(x0 / net.box) + s) * net.box)
            t = np.clip(-(d @ u) / (u @ u), 0.0, t_end)
            if np.linalg.norm(d + t * u) <= a + gap + 1e-12:
                return True
    return False


def test_straight_streamlines_leave_where_the_ray_does(packing):
    """A uniform flow: every streamline is straight, so its exit face and time are those of
    the ray from its start (exact); it stops as WALL exactly where the ray meets a bed
    sphere before leaving, and INSIDE where it starts in one."""
    _, net = packing
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 2, (300, 3)) * net.box  # unwrapped, several images
    s = nw.streamline_exits(net, None, points, velocity=_uniform)
    counts = s.counts()
    assert counts["exited"] > 50 and counts["inside"] > 50 and counts["wall"] > 20
    assert counts["stalled"] == counts["unfinished"] == counts["flat"] == 0
    np.testing.assert_array_equal(s.status == nw.INSIDE, nw.bed_gap(net, points) <= 0)
    vertices = net.pore_vertices()[s.pore] + (s.cell * net.box)[:, None]
    for i in range(len(points)):
        face, t = _ray_exit(vertices[i], points[i], U)
        if s.status[i] == nw.EXITED:
            assert s.exit_face[i] == face and s.time[i] == pytest.approx(t, rel=1e-12, abs=1e-12)
            assert s.exit[i] == net.pore_throats[s.pore[i], face]
            np.testing.assert_allclose(s.end[i], points[i] + t * U, atol=1e-12)
            assert not _ray_hits_a_sphere_by(net, points[i], U, t, 0.0)
        elif s.status[i] == nw.WALL:
            assert s.exit_face[i] == -1 and s.exit[i] == -1
            assert s.time[i] < t and _ray_hits_a_sphere_by(net, points[i], U, t, 0.03)


def test_stalled_unfinished_and_explicit_pore(packing):
    _, net = packing
    x = net.pore_coords[:3]
    still = nw.streamline_exits(net, None, x, velocity=lambda p: np.zeros_like(p))
    ok = nw.bed_gap(net, x) > 0.03
    assert np.all(still.status[ok] == nw.STALLED) and np.all(still.exit[ok] == -1)
    slow = nw.streamline_exits(net, None, x, velocity=_uniform, max_length=1e-3, max_steps=5)
    assert np.all(slow.status[ok] == nw.UNFINISHED) and np.all(slow.steps[ok] == 5)
    # a start on a face, traced through the pore on the far side of it
    t = int(np.argmax(net.throat_radius))
    a, b = net.throat_conns[t]
    point = net.throat_centre[t]
    into = 1.0 if net.throat_normal[t] @ U > 0 else -1.0
    pore, cell = (b, net.throat_shift[t]) if into > 0 else (a, np.zeros(3, int))
    s = nw.streamline_exits(net, None, point[None], [pore], [cell], velocity=_uniform)
    assert s.status[0] == nw.EXITED and s.pore[0] == pore and s.time[0] > 0
    # the same start, traced through the pore it is leaving: out at once, by that throat
    other, cell = (a, np.zeros(3, int)) if into > 0 else (b, net.throat_shift[t])
    back = nw.streamline_exits(net, None, point[None], [other], [cell], velocity=_uniform)
    assert back.status[0] == nw.EXITED and back.exit[0] == t and back.time[0] == 0.0


def test_throat_streamlines_and_the_finite_size_rule(sparse):
    """Seeds over every face, traced through the pore the flow enters, carry the flux
    through their part of the face; in a uniform flow the streamline rule of a point
    particle, mixed over the entries (index 4), tends to the flux rule, and a particle
    wider than every seed's clearance gets the flux rule (the fallback)."""
    net = sparse
    s = nw.throat_streamlines(net, None, strata=6, velocity=_uniform)
    assert np.all(s.entry_face >= 0) and np.all(s.weight > 0)
    # each seed starts on its entry face, and the flow enters the pore through it
    normal = net.pore_face_sign[s.pore, s.entry_face, None] * net.throat_normal[
        net.pore_throats[s.pore, s.entry_face]]  # fmt: skip
    assert np.all(np.sum(normal * U, axis=1) < 0)
    # the weights are the inflow through each face: they add up to every pore's inflow
    inflow = np.zeros(net.n_pores)
    np.add.at(inflow, s.pore, s.weight)
    out = net.pore_face_sign * net.throat_flux[net.pore_throats]
    np.testing.assert_allclose(inflow, np.maximum(-out, 0).sum(1), rtol=1e-10)
    assert s.counts()["exited"] > 0.9 * len(s.pore)
    rule = nw.streamline_rule(net, s)
    assert rule.shape == (net.n_pores, 5, 4)
    np.testing.assert_allclose(rule.sum(2), 1.0, atol=1e-12)
    flux = nw.flux_rule(net)
    assert np.all(rule[:, 4][flux == 0] == 0)  # no streamline leaves by an inflow face
    assert np.mean(np.abs(rule[:, 4] - flux)) < 0.03
    wide = nw.streamline_rule(net, s, particle_radius=s.clearance.max())
    np.testing.assert_allclose(wide, np.repeat(flux[:, None], 5, axis=1), atol=0)


def test_a_particle_on_its_streamline_agrees(sparse):
    """A particle carried by the uniform flow is on its streamline: at every junction
    whose streamline exits, its exit is the streamline's (agreement 1); the flux rule's
    expectation is the mean flux-rule probability of those exits."""
    net = sparse
    ts = np.linspace(0.0, 6.0, 601)
    path = np.array([0.3, 1.1, 2.2]) + ts[:, None] * U
    visits = nw.junction_passages(net, ts, path)
    entries = nw.junction_entries(visits, ts, path)
    known = visits.entry_face >= 0
    assert np.all(np.isnan(entries[~known])) and np.all(np.isfinite(entries[known]))
    s = nw.junction_streamlines(net, None, [(visits, ts, path)], velocity=_uniform)
    ok = known & (visits.exit_face >= 0)
    assert len(s.pore) == ok.sum() > 5
    np.testing.assert_array_equal(s.pore, visits.pore[ok])
    check = nw.streamline_agreement(net, [visits], s)
    exited = s.status == nw.EXITED
    assert check["streamline_traced"] == exited.sum() > 5
    assert check["streamline_exit"] == 1.0
    np.testing.assert_array_equal(s.exit[exited], visits.exit[ok][exited])
    np.testing.assert_allclose(s.time[exited], (visits.t_out - visits.t_in)[ok][exited],
                               atol=1e-9)  # fmt: skip
    flux = nw.flux_rule(net)
    assert check["flux_rule_expected_streamline_exit"] == pytest.approx(
        np.mean(flux[s.pore[exited], s.exit_face[exited]])
    )
    with pytest.raises(ValueError, match="junctions"):
        nw.streamline_agreement(net, [visits, visits], s)
    # the measured table carries the streamline rule's P and the largest outflow's
    rule = nw.streamline_rule(net, nw.throat_streamlines(net, None, velocity=_uniform))
    table = nw.junction_table(net, [visits], streamline=rule)
    np.testing.assert_array_equal(table.p_streamline,
                                  rule[table.pore, table.entry_face, table.exit_face])  # fmt: skip
    largest = nw.largest_outflow_rule(net)
    np.testing.assert_array_equal(table.p_largest_outflow, largest[table.pore, table.exit_face])
    assert np.all(np.isnan(nw.junction_table(net, [visits]).p_streamline))


def test_groups_keep_close_tracers_apart():
    from jaxsd.network._flux import _groups

    box = np.full(3, 5.0)
    points = np.array([[1.0, 1, 1], [1.01, 1, 1], [4.995, 1, 1], [3, 3, 3], [1.0, 1, 1.02]])
    groups = _groups(points, box, 3, 0.04)
    assert sorted(np.concatenate(groups).tolist()) == list(range(5))
    for g in groups:
        assert len(g) <= 3
        d = points[g][:, None] - points[g][None]
        d -= box * np.round(d / box)
        dist = np.linalg.norm(d, axis=-1)[np.triu_indices(len(g), 1)]
        assert np.all(dist > 0.04)
    assert [len(g) for g in _groups(points[[0, 3]], box, 3, 0.04)] == [2]


@pytest.fixture(scope="module")
def bcc():
    bed = scenes.cubic_array("bcc", 0.5)
    return bed, nw.pore_network(bed), jaxsd.StokesianDynamics(level="FTS", lubrication=False)


def test_bcc_symmetric_junction_in_the_bed_flow(bcc):
    """bcc (side c, spheres at c/4 (1, 1, 1) and 3c/4 (1, 1, 1)), flow along x. The line
    y = c/4, z = 3c/4 is the intersection of the mirror planes y = c/4 and z = 3c/4 of the
    bed, both symmetries of the flow: the streamline on it stays on it. It runs along the
    axis of a disphenoid pore from the midpoint of one long edge (x = c/4) to the other's
    (x = 3c/4): a streamline from the pore's centre leaves at that edge, by one of its two
    faces. Off the axis by +-delta in z the two streamlines are mirror images in z = 3c/4,
    and each leaves by the face of the edge on its own side (it cannot cross the mirror
    plane)."""
    bed, net, model = bcc
    c = net.box[0]
    delta = 0.05
    starts = np.array([[c / 2, c / 4, 3 * c / 4 + dz] for dz in (0.0, delta, -delta)])
    pore, cell = nw._passages._locate(net, starts)
    assert len(set(pore.tolist())) == 1
    s = nw.streamline_exits(net, bed, starts, model=model)
    assert np.all(s.status == nw.EXITED), s.counts()
    assert np.all(s.start_velocity[:, 0] > 0.5)
    # on the axis: it stays on it and leaves at the far edge's midpoint
    np.testing.assert_allclose(s.end[0], [3 * c / 4, c / 4, 3 * c / 4], atol=1e-4)
    vertices = net.pore_vertices()[pore[0]] + cell[0] * net.box
    corner = np.nonzero(np.abs(vertices[:, 0] - c / 4) < 1e-6)[0]  # the near long edge
    assert len(corner) == 2
    lower, upper = corner[np.argsort(vertices[corner, 2])]
    # the far edge's faces are those opposite the two near vertices
    assert s.exit_face[0] in (lower, upper)
    # off the axis: mirror images, each by the face of its own side (the face opposite the
    # lower near vertex holds the upper one)
    assert s.exit_face[1] == lower and s.exit_face[2] == upper
    mirror = s.end[2] * np.array([1, 1, -1]) + np.array([0, 0, 1.5 * c])
    np.testing.assert_allclose(s.end[1], mirror, atol=1e-4)
    assert s.time[1] == pytest.approx(s.time[2], rel=1e-4)
    assert s.time[0] == pytest.approx(s.time[1], rel=0.2)


def test_fluid_velocity_of_close_points(bcc):
    """Points closer than four tracer radii go into different solves (no overlap error),
    and the tracer velocity is the same there to the tracers' own disturbance."""
    bed, net, model = bcc
    c = net.box[0]
    x = np.array([[c / 2, c / 4, 3 * c / 4], [c / 2 + 0.015, c / 4, 3 * c / 4],
                  [c / 4, c / 4, c / 4]])  # fmt: skip
    u = nw.fluid_velocity(bed, x, model=model)
    np.testing.assert_allclose(u[0], u[1], atol=0.02)
    assert np.all(u[2] == 0.0)  # inside a bed sphere: the no-slip 0
    assert math.isclose(u[0, 1], 0.0, abs_tol=1e-4) and math.isclose(u[0, 2], 0.0, abs_tol=1e-4)

"""The pore network of a periodic bed: pores and throats from the Delaunay tessellation of
the bed centres, junction passages of trajectories, junction rules, and filtration on the
network (docs/network.md).

* **Pores** are the tetrahedra of the Delaunay tessellation of the (periodic) bed centres,
  **throats** the triangular faces two neighbouring tetrahedra share (Bryant, King & Mellor,
  Transport in Porous Media 11, 53, 1993; Al-Raoush, Thompson & Willson, Soil Sci. Soc.
  Am. J. 67, 1687, 2003). A throat's radius is the radius of the largest sphere whose
  centre lies in the face triangle and that overlaps none of the face's three bed spheres,
  ``max_p min_i (|p - c_i| - a_i)`` over the triangle (:func:`throat_radius`, exact); a
  particle of radius ``a_p`` fits through the face only if ``a_p`` is below it. A pore's
  radius is that of the sphere touching its four bed spheres (:func:`inscribed_sphere`);
  where that sphere's centre falls outside the tetrahedron, the largest of its four throat
  radii instead.
* **Export**: :meth:`PoreNetwork.to_openpnm` gives OpenPNM's network dictionary (Gostick
  et al., Computing in Science & Engineering 18, 60, 2016) of plain NumPy arrays,
  ``pore.*`` and ``throat.*``; ``net = openpnm.network.Network(); net.update(d)`` reads
  it. :meth:`PoreNetwork.save` and :func:`load` write and read it as ``.npz``.
* **Trajectories**: :func:`locate` (the pore that holds a point), :func:`junction_passages`
  (pores visited, entry and exit throats, time spent), :func:`junction_table` (measured
  P(exit | entry) beside the flux rule, the streamline rule and the largest outflow).
* **Streamlines**: :func:`fluid_velocity` (the bed's tracer flow at points),
  :func:`streamline_exits` (the tracer streamline from a point through its pore, to the
  throat it leaves by), :func:`junction_streamlines` and :func:`streamline_agreement`
  (from where a trajectory entered each pore: does the particle leave by its
  streamline's exit?), :func:`throat_streamlines` and :func:`streamline_rule` (the
  geometric, finite-size streamline rule for the network model).
* **Filtration**: :func:`filtration` walks particles over the network with a junction rule
  and captures a particle where it picks a throat narrower than itself (straining).

Everything here is NumPy (and scipy.spatial for the tessellation); the Stokes flow enters
only through :func:`fluid_velocity` (used by :func:`bed_flux` and the streamlines), which
samples it with ``jaxsd.velocities``.
"""

from jaxsd.network._filtration import (
    Filtration,
    JunctionTable,
    capture_profile,
    filtration,
    junction_table,
    measured_rule,
)
from jaxsd.network._flux import (
    balance_flux,
    bed_flux,
    bed_gap,
    fluid_velocity,
    flux_imbalance,
    flux_rule,
    largest_outflow_rule,
    superficial_flux,
    throat_points,
)
from jaxsd.network._geometry import INSIDE_TOLERANCE, JITTER, inscribed_sphere, throat_radius
from jaxsd.network._passages import Passages, junction_passages, locate, nearest_throat
from jaxsd.network._streamline import (
    EXITED,
    FLAT,
    INSIDE,
    STALLED,
    STATUS_NAMES,
    UNFINISHED,
    WALL,
    Streamlines,
    junction_entries,
    junction_streamlines,
    streamline_agreement,
    streamline_exits,
    streamline_rule,
    throat_streamlines,
)
from jaxsd.network._tessellation import PoreNetwork, load, pore_network

__all__ = ["PoreNetwork", "pore_network", "throat_radius", "inscribed_sphere", "load",
           "locate", "Passages", "junction_passages", "nearest_throat", "throat_points",
           "bed_gap", "fluid_velocity", "bed_flux", "balance_flux", "flux_imbalance",
           "superficial_flux", "flux_rule", "largest_outflow_rule", "Streamlines",
           "streamline_exits", "throat_streamlines", "streamline_rule", "junction_entries",
           "junction_streamlines", "streamline_agreement", "EXITED", "INSIDE", "WALL",
           "STALLED", "UNFINISHED", "FLAT", "STATUS_NAMES", "JunctionTable",
           "junction_table", "measured_rule", "Filtration", "filtration", "capture_profile",
           "JITTER", "INSIDE_TOLERANCE"]  # fmt: skip

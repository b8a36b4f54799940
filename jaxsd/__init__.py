"""jaxsd: Stokesian Dynamics of spheres moving through a bed of fixed spheres, in JAX.

Public API (docs/api.md): ``resistance_scalars``, ``resistance_matrix``, ``Scene``,
``velocities``, ``simulate``, ``waiting_time``, ``scenes``, ``read_bed``; model levels
(``StokesianDynamics``, ``RotnePragerYamakawa``, ``StokesDrag``), constraint methods
(``DirectElimination``, ``GluingForces``), stop conditions, sweep helpers, and the tools of
the experiments: dividing offsets, extrema and their refinement, stratified sampling. The
abstract bases to extend (``AbstractModel``, ``AbstractConstraint``, ``AbstractContact``,
``AbstractStopCondition``) and the option enums (``Level``, ``OnOverlap``, ``Direction``).
x64 is never switched on here: call ``jax.config.update("jax_enable_x64", True)`` for
float64 (tests, experiments and the command line do).
"""

from importlib import metadata as _metadata

from . import network as network
from . import plot as plot
from . import scenes as scenes
from ._analysis import waiting_time as waiting_time
from ._bedfile import read_bed as read_bed
from ._compile import default_cache_dir as default_cache_dir
from ._compile import setup_compilation as setup_compilation
from ._constraint import AbstractConstraint as AbstractConstraint
from ._constraint import DirectElimination as DirectElimination
from ._constraint import GluingForces as GluingForces
from ._contact import AbstractContact as AbstractContact
from ._contact import Repulsion as Repulsion
from ._custom_types import Direction as Direction
from ._custom_types import Level as Level
from ._custom_types import OnOverlap as OnOverlap
from ._dynamics import Trajectory as Trajectory
from ._dynamics import simulate as simulate
from ._dynamics import simulate_batch as simulate_batch
from ._extrema import Extremum as Extremum
from ._extrema import grid_extrema as grid_extrema
from ._extrema import parabola_vertex as parabola_vertex
from ._extrema import refine_extrema as refine_extrema
from ._iterative import BlockDiagonal as BlockDiagonal
from ._iterative import IterativeSolve as IterativeSolve
from ._iterative import MobileCholesky as MobileCholesky
from ._iterative import PairBlocks as PairBlocks
from ._iterative import matrix_free_far_field as matrix_free_far_field
from ._local import LocalSolve as LocalSolve
from ._models import AbstractModel as AbstractModel
from ._models import RotnePragerYamakawa as RotnePragerYamakawa
from ._models import StokesDrag as StokesDrag
from ._models import StokesianDynamics as StokesianDynamics
from ._progress import chunked_vmap as chunked_vmap
from ._resistance import ResistanceDiagnostics as ResistanceDiagnostics
from ._resistance import grand_resistance_matrix as grand_resistance_matrix
from ._resistance import resistance_matrix as resistance_matrix
from ._sampling import stratified_mean as stratified_mean
from ._sampling import stratified_triangle_points as stratified_triangle_points
from ._scene import Oscillation as Oscillation
from ._scene import Scene as Scene
from ._scenefile import SceneFile as SceneFile
from ._scenefile import ScenefileError as ScenefileError
from ._scenefile import read_scene_file as read_scene_file
from ._settings import ModelErrorWarning as ModelErrorWarning
from ._settings import settings_for as settings_for
from ._sharding import sharded_vmap as sharded_vmap
from ._stops import AbstractStopCondition as AbstractStopCondition
from ._stops import CrossPlane as CrossPlane
from ._stops import LeaveBox as LeaveBox
from ._stops import Result as Result
from ._stops import Trapped as Trapped
from ._streamline import DividingOffset as DividingOffset
from ._streamline import DividingProblem as DividingProblem
from ._streamline import channel_2d11 as channel_2d11
from ._streamline import channel_3d13 as channel_3d13
from ._streamline import dividing_offset as dividing_offset
from ._streamline import dividing_offset_bisection as dividing_offset_bisection
from ._streamline import polar_angle as polar_angle
from ._streamline import stagnation_angle as stagnation_angle
from ._threads import blas_threads as blas_threads
from ._threads import limit_at_import as _limit_at_import
from ._twobody import resistance_scalars as resistance_scalars
from ._velocities import Velocities as Velocities
from ._velocities import velocities as velocities

_limit_at_import()  # one BLAS thread unless the user chose (jaxsd/_threads.py)

try:
    __version__ = _metadata.version("jaxsd")
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0.0.0+unknown"

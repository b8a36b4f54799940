"""Two-sphere resistance scalars of Jeffrey & Onishi (1984) and Jeffrey (1992): series and
near-contact forms (`_series`), the shipped table (`_table`) and its JAX interpolation
(`_interp`)."""

from ._interp import ScalarRows as ScalarRows
from ._interp import resistance_scalar_rows as resistance_scalar_rows
from ._interp import resistance_scalars as resistance_scalars

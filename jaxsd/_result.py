"""``Trajectory.result``: an integer result code that prints its name.

The code stays an integer array (a PyTree leaf, so that ``jax.vmap`` stacks it and
``simulate_batch`` returns one per member); the wrapper only names it:
``print(traj.result)`` shows ``event``, a batch shows ``['event' 'successful' ...]``.
Comparisons with the integer codes of :class:`jaxsd.Result` work as before
(``traj.result == jaxsd.Result.event``), as do ``int(...)`` and ``np.asarray(...)``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

__all__ = ["ResultCode"]


def _code(other):
    return other.code if isinstance(other, ResultCode) else other


class ResultCode(eqx.Module):
    """An integer result code (or an array of them) with names; see :class:`Result`."""

    code: Array

    @property
    def name(self):
        """The name (a str), or an array of names for a batch."""
        from ._stops import Result

        codes = np.asarray(self.code)
        if codes.ndim == 0:
            return Result.name(codes)
        return np.asarray(Result.names, dtype=object)[codes]

    def __repr__(self) -> str:
        if isinstance(self.code, jax.core.Tracer):
            return f"ResultCode({self.code})"
        name = self.name
        return name if isinstance(name, str) else str(name.astype(str))

    __str__ = __repr__

    def __eq__(self, other):  # elementwise, as for the integer codes
        return jnp.asarray(self.code) == _code(other)

    def __ne__(self, other):
        return jnp.asarray(self.code) != _code(other)

    __hash__ = None

    def __int__(self) -> int:
        return int(self.code)

    __index__ = __int__

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.code, dtype=dtype)

    def __jax_array__(self):
        return jnp.asarray(self.code)

    def __getitem__(self, index):
        return ResultCode(self.code[index])

    def __len__(self) -> int:
        return len(self.code)

    @property
    def shape(self):
        return jnp.shape(self.code)

    @property
    def dtype(self):
        return jnp.result_type(self.code)

    def astype(self, dtype):
        return jnp.asarray(self.code).astype(dtype)

    @property
    def ndim(self) -> int:
        return jnp.ndim(self.code)

    def item(self) -> int:
        return int(self.code)

    def tolist(self):
        return np.asarray(self.code).tolist()

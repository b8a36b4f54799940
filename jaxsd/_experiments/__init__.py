"""Implementations of the experiments of SPEC section 6 (run by ``jaxsd run`` and by the
thin scripts in ``experiments/``). Each module has ``run(out, quick) -> Path`` returning the
path of the ``summary.json`` it wrote."""


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend, or None when the optional
    ``plot`` extra is not installed (the experiments then write data without figures)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt

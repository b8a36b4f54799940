"""E4 — a waiting sphere perturbed by a passing one (SPEC section 6).

Same as `jaxsd run E4 [--quick] [--out DIR]`.
"""

import sys

from jaxsd._cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "E4", *sys.argv[1:]]))

"""E3 — waiting time at a stagnation point (SPEC section 6).

Same as `jaxsd run E3 [--quick] [--out DIR]`.
"""

import sys

from jaxsd._cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "E3", *sys.argv[1:]]))

"""E5 — relaunching trapped spheres (SPEC section 6).

Same as `jaxsd run E5 [--quick] [--out DIR]`.
"""

import sys

from jaxsd._cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "E5", *sys.argv[1:]]))

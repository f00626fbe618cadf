"""Prints the environment that makes this machine compute as an older CPU would, one
``NAME=VALUE`` a line, after checking that each setting changes the bits of a computation here
(so the step that uses it cannot pass by doing nothing); exits 1 when the OpenBLAS one does not.

- ``OPENBLAS_CORETYPE=Prescott``: OpenBLAS's kernels for an old core (matmul sums in another
  order);
- ``NPY_DISABLE_CPU_FEATURES``: numpy's SIMD loops of the newest feature group this CPU has
  turned off (another tanh, say), where numpy finds such a group.
"""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = """
import hashlib, numpy as np
r = np.random.default_rng(0)
a, b = r.standard_normal((300, 300)), r.standard_normal((300, 300))
x = np.linspace(-20, 20, 100001)
print(hashlib.sha256((a @ b).tobytes()).hexdigest(), hashlib.sha256(np.tanh(x).tobytes()).hexdigest())
"""

FOUND = """
import numpy as np
try:
    from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
except ImportError:
    from numpy.core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
groups = [g for g in ("X86_V4", "X86_V3") if g in __cpu_dispatch__ and g not in __cpu_baseline__]
print(next((g for g in groups if __cpu_features__.get(g)), ""))
"""


def probe(env: dict[str, str]) -> tuple[str, str]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env={**os.environ, **env}, capture_output=True, text=True
    )
    if out.returncode != 0:
        sys.exit(f"the probe failed with {env}: {out.stderr.strip()}")
    matmul, tanh = out.stdout.split()
    return matmul, tanh


def main() -> int:
    here = probe({})
    blas = {"OPENBLAS_CORETYPE": "Prescott"}
    if probe(blas)[0] == here[0]:
        print("OPENBLAS_CORETYPE=Prescott does not change a matmul's bits here", file=sys.stderr)
        return 1
    print("# OPENBLAS_CORETYPE=Prescott: a 300x300 matmul's bits change", file=sys.stderr)
    chosen = dict(blas)
    group = subprocess.run(
        [sys.executable, "-c", FOUND], capture_output=True, text=True
    ).stdout.strip()
    if group and probe({"NPY_DISABLE_CPU_FEATURES": group})[1] != here[1]:
        chosen["NPY_DISABLE_CPU_FEATURES"] = group
        print(f"# NPY_DISABLE_CPU_FEATURES={group}: np.tanh's bits change", file=sys.stderr)
    for k, v in chosen.items():
        print(f"{k}={v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

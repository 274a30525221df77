"""Build the compiled kernels (proprioslam/kernels/*.pyx); everything else is in pyproject.toml.

Why compiled ahead of time and not at run time (numba): `proprioslam map` is a short process,
and a just-in-time compiler's import and first-call set-up (0.6-0.7 s) was a fifth of a 20 m
map. The kernels are plain loops over float64 arrays; -ffp-contract=off keeps every
multiply-add rounded as written (no fused multiply-add), so results do not depend on the CPU.
"""

from pathlib import Path

from Cython.Build import cythonize
from setuptools import Extension, setup

KERNELS = sorted(Path("proprioslam/kernels").glob("*.pyx"))

extensions = [
    Extension(
        f"proprioslam.kernels.{path.stem}",
        [str(path)],
        extra_compile_args=["-ffp-contract=off", "-fno-fast-math"],
    )
    for path in KERNELS
]

setup(
    ext_modules=cythonize(
        extensions,
        language_level=3,
        compiler_directives={
            "boundscheck": False,
            "wraparound": False,
            "initializedcheck": False,
        },
    )
)

"""Build glue: maps the repo folders onto the ``suturekit`` import package and
compiles the native extensions. Metadata lives in pyproject.toml."""
from pybind11.setup_helpers import Pybind11Extension, build_ext
from setuptools import find_packages, setup

PACKAGE_DIRS = {
    "suturekit": "src/suturekit",
    "suturekit.framework": "framework",
    "suturekit.plugins": "plugins",
    # data-only packages: the built-in pipelines and the bundled sample pair
    "suturekit.pipelines": "pipelines",
    "suturekit.data": "data",
}


def _packages() -> list[str]:
    found = ["suturekit"]
    for name, folder in PACKAGE_DIRS.items():
        if name == "suturekit":
            continue
        found.append(name)
        found += [f"{name}.{sub}" for sub in find_packages(folder, exclude=["*.__pycache__"])]
    return found


# One line per native module: Pybind11Extension("suturekit.<dotted>", ["<source>.cpp"]).
EXTENSIONS = [
    Pybind11Extension("suturekit.plugins.solvers._fmm", ["plugins/solvers/_fmm.cpp"], cxx_std=17, extra_compile_args=["-O3"]),
    Pybind11Extension("suturekit.plugins.matchers._photometric", ["plugins/matchers/_photometric.cpp"], cxx_std=17, extra_compile_args=["-O3", "-pthread"], extra_link_args=["-pthread"]),
    Pybind11Extension("suturekit.plugins.filters._vesselness", ["plugins/filters/_vesselness.cpp"], cxx_std=17, extra_compile_args=["-O3", "-fno-math-errno", "-fno-trapping-math"]),
]

setup(
    package_dir=PACKAGE_DIRS,
    packages=_packages(),
    ext_modules=EXTENSIONS,
    cmdclass={"build_ext": build_ext},
)

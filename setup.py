"""Build of the compiled navigation kernels (the rest of the package is in pyproject.toml).

The extension is optional: without a C compiler the install goes on and the model runs on
its numpy implementation (sinsd.models.kernels.BACKEND says which is in use)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("sinsd.models._navkernels", ["sinsd/models/_navkernels.c"],
                             extra_compile_args=["-O3", "-std=c99"], optional=True)])

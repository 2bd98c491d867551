"""Coverage-guided fuzzing (atheris) of everything that parses bytes from outside.

``python -m fuzz run --target all --seconds 60`` (docs/fuzzing.md).  The targets are in
:mod:`fuzz.harness` (importable without atheris), the runner in :mod:`fuzz.run`, the link input
layout in :mod:`fuzz.frames`, the seed corpus generator in :mod:`fuzz.seeds`.  Nothing here is
imported at package import: the worker must import the code under test inside atheris's
instrumentation.
"""

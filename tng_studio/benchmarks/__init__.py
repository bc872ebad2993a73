"""The benchmarks: programs that measure the project and print figures, never part of it.

One module a target of ``tng-studio bench`` — :mod:`~tng_studio.benchmarks.store`,
:mod:`~tng_studio.benchmarks.fuzz`, :mod:`~tng_studio.benchmarks.progress`,
:mod:`~tng_studio.benchmarks.int8`, :mod:`~tng_studio.benchmarks.localise`,
:mod:`~tng_studio.benchmarks.features`, :mod:`~tng_studio.benchmarks.recovery` and
:mod:`~tng_studio.benchmarks.studio` (with its page script and probes) — and three run as
``python -m tng_studio.benchmarks.<name>``: :mod:`~tng_studio.benchmarks.encoder` (the encoder's
backends), :mod:`~tng_studio.benchmarks.step` (perception per control step) and
:mod:`~tng_studio.benchmarks.cache` (feature caching). ``bench sim`` is the simulator's own
(:mod:`sim.bench`), so that the simulator stays free of this package.

They may import anything of the project; nothing but the CLI imports them (an import-linter
contract in pyproject.toml keeps it so), so the package itself never depends on a benchmark.
"""

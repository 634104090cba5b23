"""The test suite: a package, so its twins (:mod:`tests.twins`) import by name from the tests and the benchmarks."""

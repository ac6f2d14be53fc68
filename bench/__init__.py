"""trackenv's benchmarks and lab notebooks: the scripts behind the README's numbers and the
exploration kept for the record. Run each from the repository root as ``python -m bench.NAME``
(the index, which script backs which number: ``bench/README.md``)."""

"""docs/BENCHMARKS.md, one module per section. ``document`` puts the sections together;
``results`` and ``runs`` read ``benchmarks/results/``; ``numbers`` holds the cell formats
that every table shares. Entry point: ``benchmarks/write_report.py``."""

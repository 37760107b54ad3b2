"""Turn benchmarks/results/ into docs/BENCHMARKS.md and its PNG plots (docs/img/).

    python benchmarks/write_report.py

Every number in the report is read from the JSON files the benchmark scripts wrote:
``adaptation/*.json`` (one file per adaptation run, ``benchmarks/adaptation_benchmark.py``),
``poses.json``, ``load_faults.json``, ``base_models*.json``, ``resolution.json``, ``speed.json``,
``service_latency.json``, ``clip_to_version.json``, ``fleet.json``, ``soak.json`` and ``scale.json``.
Runs that are missing are reported as missing ("n of 3 runs"); spreads are the sample standard
deviation over seeds. The goals are checked here, each with the numbers it was decided on. The
sections are rendered by the ``report`` package beside this script, one module each.
"""

from report.document import main

if __name__ == "__main__":
    main()

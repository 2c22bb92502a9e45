"""The benchmark: grids of env x reward x agent x seed, their results and reports.

``stagegym bench`` / ``stagegym report`` drive it from the command line (:mod:`stagegym.bench_cli`);
from Python::

    from stagegym.bench.config import make_config
    from stagegym.bench.run import run_bench
    from stagegym.bench.report import write_report

    cfg = make_config(env=["PushBall"], agent=["expert", "random"], seeds=[0, 1], out="results/demo.jsonl")
    result = run_bench(cfg)
    write_report(result.out)

Submodules, one job each: ``config`` (the grid dataclass and run keys), ``agents`` (agents through the
``stagegym.agents`` entry points), ``run`` (planning and dispatch: processes or Ray), ``execute`` (one
run: env, training, evaluation), ``provenance`` (code version and host of a record), ``progress`` (the
live view), ``store`` (crash-safe JSONL), ``metrics`` (Spearman, IQM, stratified bootstrap),
``methods`` (records grouped into methods and cells), ``tables``, ``plots`` and ``report`` (the files
``stagegym report`` writes). Nothing heavy is imported here. The reference agents ``random`` and
``expert`` live in :mod:`stagegym.baselines.reference`.
"""

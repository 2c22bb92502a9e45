"""The benchmark: grids of env x reward x agent x seed, their results and reports.

``stagegym bench`` / ``stagegym report`` drive it from the command line (:mod:`stagegym.bench_cli`);
from Python::

    from stagegym.bench.config import make_config
    from stagegym.bench.runner import run_bench
    from stagegym.bench.report import write_report

    cfg = make_config(env=["PushBall"], agent=["expert", "random"], seeds=[0, 1], out="results/demo.jsonl")
    result = run_bench(cfg)
    write_report(result.out)

Submodules: ``config`` (the grid dataclass and run keys), ``agents`` (lazy agent registry, random and
expert agents), ``runner`` (execution: processes or Ray), ``store`` (crash-safe JSONL), ``metrics``
(Spearman, IQM, stratified bootstrap), ``report`` (tables and plots). Nothing heavy is imported here.
"""

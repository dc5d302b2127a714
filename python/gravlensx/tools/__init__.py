"""Benchmark and stress tooling behind the ``gravlensx`` command line: not
part of the API, and free to use what the API does not need (matplotlib,
flip_evaluator and the neural fields, loaded on first use by
:mod:`gravlensx._optional`).

- :mod:`.metrics`: image and ray errors (PSNR, SSIM, FLIP, exit angles) and the Pareto front;
- :mod:`.report`: the machine description and Markdown tables the reports share;
- :mod:`.bench`, :mod:`.bench_neural`: time against error, classical and neural;
- :mod:`.stress`, :mod:`.stress_neural`: the numerical stress suites.
"""

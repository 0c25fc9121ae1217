"""reorientbot: learned object reorientation for specific-posed placement.

This package is the application, the top floor: the command line, the pipeline, data generation, evaluation and
benchmarks, built on :mod:`sim`, :mod:`plan` and :mod:`learn`. Conventions, errors and the dataset format live in
the foundation :mod:`rbcore`.
"""

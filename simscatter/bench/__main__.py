"""``python -m simscatter.bench``: the benchmarks' command line (:mod:`simscatter.bench.cli`)."""
import sys

from .cli import main

sys.exit(main())

"""python -m biped_bench.cli"""

from biped_bench.cli import main

main()

"""python -m biped_bench.cli"""

from biped_bench.cli import main

# Guarded: a spawned worker process imports the main module again, and must not run the CLI.
if __name__ == "__main__":
    main()

"""`python -m boresight.cli …`: the command line (the console script is the usual way)."""

from boresight.cli import main

if __name__ == "__main__":
    main()

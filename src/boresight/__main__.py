"""`python -m boresight …`: the command line."""

from boresight.cli import main

if __name__ == "__main__":
    main()

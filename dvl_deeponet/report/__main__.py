"""`python -m dvl_deeponet.report key=value ...`."""

from .command import main

if __name__ == "__main__":
    main()

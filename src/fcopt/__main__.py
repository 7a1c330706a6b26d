"""``python -m fcopt``: the same as the ``fcopt`` command."""

from fcopt.cli import main

main()

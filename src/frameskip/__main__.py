"""``python -m frameskip`` runs the command line (also under ``torchrun -m frameskip``)."""

from frameskip.cli import main

main()

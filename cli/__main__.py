"""``python -m catavs.cli``: the catavs command line (how launches start their services)."""

from catavs.cli.main import main

main()

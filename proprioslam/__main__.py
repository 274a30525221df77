"""`python -m proprioslam ...`: the same as the installed `proprioslam` command."""

from proprioslam.cli import console_main

console_main()

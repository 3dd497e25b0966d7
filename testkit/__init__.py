"""What tests/ and bench/ share, so that neither imports the other: the plain reference
implementation (the tests' oracle and bench's speed baseline), the in-process `redq` runner and the
hostile-run toolkit (the tests' attacks and bench/attacks.py's). Imports redq_cli and nothing of
tests/ or bench/.
"""

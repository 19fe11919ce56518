"""Tools that drive the product from outside: `pbsc bench` (bench.py), `pbsc soak` (soak.py) and
the harness that starts and stops a `pbsc demo` process (harness.py), shared with the tests.

May import anything of the project; nothing of the project imports it but app/cli.py.
"""

"""terrashade edges: the ``terrashade`` command line (and, later, the HTTP service).

Composes :mod:`compute` and :mod:`tiles`; the only package that knows exit codes and status codes.
"""

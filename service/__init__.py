"""terrashade's edges and what they share: the job layer (:mod:`service.jobs`), the HTTP room
(:mod:`service.http`), the CLI room (:mod:`service.cli`), the facts (:mod:`service.facts`), the one
error table (:mod:`service.errors`) and the settings (:mod:`service.settings`).

Composes :mod:`compute` and :mod:`tiles`; the only package that knows exit codes and status codes.
"""

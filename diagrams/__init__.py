"""Assemblies: functions that wire flexarm_drake's components into Drake Diagrams.

Each module builds one diagram and offers a ``run`` (or ``simulate``) function that
simulates it and returns plain arrays; the components never know what they are wired to.
"""

"""Console widgets: the sonar fan, the error plots, thrust bars and text panels.

Each widget only renders what it is given (telemetry dicts and frame packets from
:mod:`core.channel`); none computes control or talks to the core.
"""

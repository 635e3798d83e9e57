"""sonarservo: the command that composes the core, the simulator and the console (:mod:`sonarservo.cli`)."""

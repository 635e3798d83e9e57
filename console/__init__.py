"""sonarservo operator console (Textual). Renders telemetry and sends commands; computes nothing."""

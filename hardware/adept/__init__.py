"""Adept Cobra 600: simple_message codec, TCP driver, emulator, SCARA kinematics, V+ server program."""

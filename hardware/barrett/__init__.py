"""Barrett Hand BH8-262: supervisory-mode serial driver and its pseudo-terminal emulator."""

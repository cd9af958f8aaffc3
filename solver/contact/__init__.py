"""The event-driven contact engine: planar (thesis §4.3) and solid (§5.4) interval models over one skeleton."""

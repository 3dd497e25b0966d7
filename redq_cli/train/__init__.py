"""The training process: the loop, the session owning the process, progress display, events,
bench."""

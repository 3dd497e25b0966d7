"""The run folder: paths and containment, typed records, checkpoint store, durable files and
locks."""

"""Process glue: message schema, Zenoh sessions and key expressions, the vision and controller processes,
Rerun logging and the ``hmvfas`` command line. The only package that knows both dms and control."""

"""Cutting a source into chunks and assembling each chunk's frames while streaming.

- :mod:`.segments`: chunks from a sidecar's segments (they always win);
- :mod:`.methods`: the registered chunkers, one module each, chosen by ``chunk.method``
  (:data:`traceforge.registry.CHUNKERS`);
- :mod:`.events`: the motion analysis behind the "events" chunker;
- :mod:`.clips`: each chunk's frames, assembled while the source streams.

Nothing is imported here, so listing the chunkers (config validation, the API process) stays light.
"""

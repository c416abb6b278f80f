"""The shared vocabulary, importing nothing else in ptc: frames and CFA helpers, typed errors, the quantity registry, results and their JSON, buffers, atomic files, the version."""

"""Demo-encoder training on the procedural rooms (needs the synthetic world from `loaders.synthetic`)."""

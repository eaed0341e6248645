"""The dockerised harness's library: base helpers, stacks and probes, the build, the scenarios."""

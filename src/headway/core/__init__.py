"""Physics and data: scenarios, path sets, the compiled network, the dynamics kernel and result
files. Imports nothing else of headway (docs/architecture.md)."""

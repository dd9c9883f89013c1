"""What several test modules share, by concern: `configs` (the repository and tiny configs),
`commands` (the `tagrl` command and its output), `runs` (two runs compared), `ray_nodes`
(Ray started for a test), `net` (loopback ports), `files` (maps, sidecars, a malicious
checkpoint), `batches` (a tiny model's minibatches) and `reference` (the slow plain-loop
references of the kernels)."""

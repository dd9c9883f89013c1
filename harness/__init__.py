"""What the tests and the benchmarks drive the service with, and measure it by: hostile gRPC
clients and a server process to aim them at (`probes`), a run's processes from /proc
(`processes`). Neither the library nor the service imports it."""

"""Benchmark tools: `d2r bench`, its load generator and gRPC echo floor (client processes),
and the frame-path tracer behind docs/architecture.md. Measurements live in docs/."""

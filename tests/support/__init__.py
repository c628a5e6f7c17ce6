"""What the tests share (never a test themselves).

helpers   sensor frames and the tracemalloc check of the tick's lasting memory
plants    the registry of `Plant` implementations for the conformance test
realtime  the 1 kHz host loop's scheduling for the hardware tests on the emulators
fakes     the real app over a store with a `FakeController` (the loop's real command handling)
clinical  a logged-in client of an app with every router over a real SQLite file
serve     a real `kneetune serve` on free loopback ports (the system tests' `served`)
"""

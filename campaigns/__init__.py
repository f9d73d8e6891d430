"""Fault and fuzzing campaigns: hostile input thrown at the runtime, its invariants checked.

Each campaign is a library here (the tests run short, seeded versions of it) and a command in
`bench/` that runs the long version and prints its figures. The runtime never imports this
package; it drives the runtime from outside, as a hostile bus, master or power supply would.
"""

"""XCP fuzzing: hostile command packets against the slave in process, every answer judged by
what a master learns from it (`fuzz`, `judge`), the loop's lateness under a flood (`lateness`)
and a seed/key brute force (`brute_force`)."""

"""What every `ecu-runtime` sub-command shares: the table of commands, printing results, output
files that never lose a user's data. Neither `cli` nor `xcp` (whose `a2l` and `cal` commands live
beside the slave they describe) imports the other for these."""

from benchmarks.run.cli import main

main()

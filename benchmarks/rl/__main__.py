from benchmarks.rl.cli import main

main()

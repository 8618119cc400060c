from aoibench.cli import main

main()

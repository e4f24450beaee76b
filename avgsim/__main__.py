from avgsim.cli import main

main()

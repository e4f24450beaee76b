from avgsim.cli import main

if __name__ == "__main__":  # spawned sweep workers import this module too
    main()

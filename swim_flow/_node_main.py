"""Process entry of a node (kept separate so ``swim_flow.node`` is imported only once)."""

from swim_flow.node import main

if __name__ == "__main__":
    main()

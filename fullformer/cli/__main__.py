"""`python -m fullformer.cli ...` (what `torchrun -m fullformer.cli train ...` runs): the `fullformer` command."""
from . import main

if __name__ == "__main__":
    main()

"""The application: wires behaviours to drivers, talks to the terminal, draws (DESIGN.md §2)."""

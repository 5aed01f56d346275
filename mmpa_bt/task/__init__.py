"""What an operator edits and what teaching writes: node schemas, task files, bundles."""

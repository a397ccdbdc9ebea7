"""The package's own validator of the file contracts (docs/design.md §4–§6, §9).

``edgefbg check dataset|model|bag PATH`` and the tests call `checks.files.check`; it returns
one line per violation (empty when the file honours the contract) and never raises for a bad
file: a file that cannot even be opened is itself a violation. The rules are written here, in the
package, so a user's clone needs nothing beside it; the loaders (`data.dataset.load`,
`runtime.onnx_model`) apply the same rule functions at load time.
"""

"""The map's internals (GWR-R): node tables, the search (cells and node tree), one input compiled,
adaptation, neighbourhood and temporal edges, chains, samplers, parameters and the file format.
The memories users import are one level up, in :mod:`mapreplay.memory`."""

"""The planner's parts, each called by `dijkstra_planner.plan` or its command line.

    planner.probes       probes of the grid's edges in the vector env, their journal, the settle rule
    planner.edge_costs   what an edge costs once its probe succeeded, and the hazard charge from walks
    planner.route_choice which route each cell keeps among several plans: cheapest, or best walked
    planner.recipes      the named settings: paper, trap, maze, default
"""

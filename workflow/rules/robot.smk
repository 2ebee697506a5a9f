# The robot model (Cosserat rod statics): an overview of what the physics model does.


rule robot_model:
    """Shapes with each tendon pulled, tension against displacement, tip workspace."""
    input:
        robot=ROBOT_SPEC,
    output:
        summary="results/robot/robot_model.json",
        figure=report(
            "results/robot/robot_model.png",
            caption="../report/robot_model.rst",
            category="1. Robot",
        ),
    log:
        "results/logs/robot_model.log",
    benchmark:
        "results/benchmarks/rules/robot_model.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    params:
        settings=config["robot_model"],
        # the collection's support: the workspace is sampled where the data lies
        max_total_pull=config["simulation"]["grid"]["max_total_pull"],
        seed=config["seed"],
    script:
        "../../scripts/robot_model.py"

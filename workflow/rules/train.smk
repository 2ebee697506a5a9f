# The mixture density network: one tracking parent run per sweep, one job per (combination of
# swept settings, K), then the choice of K (mode-collapse check) and Figs. 4 and 5.


rule mlflow_parent:
    """Creates the tracking store, the experiment and the sweep's parent run, once."""
    output:
        parent="results/mlflow/parent_run.json",
    params:
        mlflow=config["mlflow"],
        train=config["train"],
    log:
        "results/logs/mlflow_parent.log",
    benchmark:
        "results/benchmarks/rules/mlflow_parent.tsv"
    conda:
        ENV
    script:
        "../../scripts/mlflow_parent.py"


rule train_model:
    """Trains one model of the sweep and evaluates it on the test split."""
    input:
        configurations="results/dataset/configurations.parquet",
        points="results/dataset/points.parquet",
        metadata="results/dataset/dataset.json",
        parent="results/mlflow/parent_run.json",
    output:
        weights="results/models/{combo}/K{k}/model.pt",
        model="results/models/{combo}/K{k}/model.json",
        metrics="results/models/{combo}/K{k}/metrics.json",
    params:
        settings=lambda wildcards: SWEEP[wildcards.combo],
        collapse_threshold=config["train"]["collapse_threshold"],
        seed=config["seed"],
    wildcard_constraints:
        k=r"\d+",
    log:
        "results/logs/train_model/{combo}_K{k}.log",
    benchmark:
        "results/benchmarks/rules/train_model/{combo}_K{k}.tsv"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=60,
    conda:
        ENV
    script:
        "../../scripts/train_model.py"


rule select_model:
    """The paper's choice of K; the chosen model; Fig. 4; the parent run's summary."""
    input:
        metrics=expand("results/models/{combo}/K{k}/metrics.json", combo=SWEEP, k=COMPONENTS),
        parent="results/mlflow/parent_run.json",
    output:
        selection="results/models/selection.json",
        weights="results/models/chosen/model.pt",
        model="results/models/chosen/model.json",
        fig4="results/figures/fig4_nll_vs_components.png",
        sweep="results/figures/sweep_test_nll.png",
    log:
        "results/logs/select_model.log",
    benchmark:
        "results/benchmarks/rules/select_model.tsv"
    conda:
        ENV
    script:
        "../../scripts/select_model.py"


rule fig5:
    """Samples of the chosen GMM beside the ground truth at two test configurations."""
    input:
        model="results/models/chosen/model.json",
        metadata="results/dataset/dataset.json",
        parent="results/mlflow/parent_run.json",
    output:
        figure="results/figures/fig5_gmm_samples.png",
    params:
        samples=config["train"]["fig5_samples"],
        seed=config["seed"],
    log:
        "results/logs/fig5.log",
    benchmark:
        "results/benchmarks/rules/fig5.tsv"
    resources:
        mem_mb=6000,
    conda:
        ENV
    script:
        "../../scripts/fig5.py"


rule models:
    input:
        rules.select_model.output,
        rules.fig5.output,

# An example hyperparameter sweep, laid over the paper config:
#   ./reproduce.sh models --configfile config/config.yaml config/sweep-example.yaml
# Every setting given as a list is swept: 2 x 2 combinations x the K of train.components,
# each its own job (its seeds trained together) and folder (results/models/<combination>/K<k>/),
# and every model its own MLflow child run.
train:
  components: [3, 5, 7]
  hidden: [64, 128]
  learning_rate: [0.001, 0.003]

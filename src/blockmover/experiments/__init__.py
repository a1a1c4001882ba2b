"""The harness around the core: what runs many runs and judges them.

`runner` trains the runs of the paper's tables (`blockmover reproduce`) and `tables` builds
Tables 1 and 2 from their folders, with `paper`'s published rows and `floors`' language-blind
rows; `sweep` is the hyperparameter search (`blockmover sweep`); `cluster` joins or starts Ray;
`kfold` trains the scene-grouped k-fold inside train (`blockmover kfold`) and `compare` judges
two sets of runs seed by seed, with bootstrap intervals over moves and over scenes
(`blockmover compare`); `yardsticks` scores the language-blind predictors behind the Bisk et
al. rows (`python -m blockmover.experiments.yardsticks`). The core (config, data, model, losses, train, predict, evaluate, api)
imports nothing from here.
"""

# The paper's full model (Table 1 "Full Model (Expectation)"): all block features,
# CNN-filter attention, expectation loss, joint training. Every default in config.py.
name: full

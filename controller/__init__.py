"""DNN-RISE (the paper's controller), RISE without the DNN, and the paper's PD baseline."""

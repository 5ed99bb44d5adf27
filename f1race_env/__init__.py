"""f1race_env: F1TENTH single-track racing simulator with PettingZoo and Gymnasium APIs."""

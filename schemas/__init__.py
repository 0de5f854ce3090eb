"""The bus contract: message models (`messages`), key expressions (`keys`) and the file formats that
services and deployments share (`robot_model`, `prior_map`)."""

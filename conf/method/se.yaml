# squared-exponential ARD kernel on the controller parameters
name: se
options: {}

# Intelligent Trial and Error (MAP-Elites map + M-BOA); not implemented yet
name: ite
options: {}

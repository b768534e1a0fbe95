apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: dream2reward
spec:
  minAvailable: 1
  selector:
    matchLabels: {app: dream2reward}
